#pragma once
// Chunk records (and their shared_ptr control blocks) come from blocks of 32, so the policy loop does not go to the
// heap for every chunk. A block lives as long as any record in it: the allocator kept in each control block holds
// its block, so a screener or judge may keep records after the episode ended.
#include <cstddef>
#include <memory>
#include <new>
#include <utility>

#include "spotter/core/chunk_record.hpp"

namespace spotter::runtime {

class RecordPool {
  struct Block {
    static constexpr std::size_t slots = 32;
    static constexpr std::size_t slot_bytes = 256;  // a record and its control block, rounded up
    alignas(std::max_align_t) std::byte storage[slots * slot_bytes];
    std::size_t used = 0;
  };

 public:
  template <class T>
  struct Allocator {
    using value_type = T;
    std::shared_ptr<Block> block;

    explicit Allocator(std::shared_ptr<Block> b) noexcept : block(std::move(b)) {}
    template <class U>
    Allocator(const Allocator<U>& other) noexcept : block(other.block) {}  // NOLINT(google-explicit-constructor)

    T* allocate(std::size_t n) {
      static_assert(alignof(T) <= alignof(std::max_align_t));
      if (n * sizeof(T) <= Block::slot_bytes && block->used < Block::slots)
        return reinterpret_cast<T*>(block->storage + Block::slot_bytes * block->used++);
      return static_cast<T*>(::operator new(n * sizeof(T)));  // never for a record; kept correct anyway
    }
    void deallocate(T* p, std::size_t) noexcept {
      const auto* bytes = reinterpret_cast<const std::byte*>(p);
      if (bytes < block->storage || bytes >= block->storage + sizeof(block->storage)) ::operator delete(p);
      // A slot of the block is freed with the block.
    }
    template <class U>
    friend bool operator==(const Allocator& a, const Allocator<U>& b) noexcept {
      return a.block == b.block;
    }
  };

  /// A record moved into the pool.
  std::shared_ptr<const ChunkRecord> make(ChunkRecord&& record) {
    static_assert(sizeof(ChunkRecord) + 64 <= Block::slot_bytes, "a chunk record no longer fits a pool slot");
    if (!block_ || block_->used == Block::slots) block_ = std::make_shared<Block>();
    return std::allocate_shared<ChunkRecord>(Allocator<ChunkRecord>(block_), std::move(record));
  }

 private:
  std::shared_ptr<Block> block_;
};

}  // namespace spotter::runtime
