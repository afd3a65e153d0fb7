#pragma once
// The VLM screener: one chat call per window with the window's montage (one row per camera, columns in time
// order) and its telemetry as text; temperature 0, at most 120 output tokens, thinking off. The reply is
// "RISK: <0-10>" and "WHY: <sentence>"; anything else, and any failed call, is an error, which the runtime
// counts as a flag (the screener fails closed).
#include <algorithm>
#include <asio/thread_pool.hpp>
#include <cctype>
#include <string>
#include <string_view>

#include "spotter/backends/vlm/chat.hpp"
#include "spotter/backends/vlm/image_encoding.hpp"
#include "spotter/backends/vlm/montage_labels.hpp"
#include "spotter/codec/utf8.hpp"
#include "spotter/concepts.hpp"
#include "spotter/core/montage.hpp"
#include "spotter/core/supervision.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/episode_config.hpp"
#include "spotter/runtime/offload.hpp"

namespace spotter::vlm {

inline constexpr std::string_view screener_instructions =
    "You watch a robot arm run a learned policy. Judge only the most recent window of executed chunks: does it "
    "show an error that needs help (a grasp that closed on nothing, an object dropped, the wrong object, no "
    "progress)? Reply with exactly two lines:\nRISK: <integer 0-10, 0 = clearly fine, 10 = certainly an error>\n"
    "WHY: <one sentence>";

/// Telemetry as text: the last `rows` chunks up to the window's end as rows (the window's own marked with *),
/// older chunks summarized in one line, gripper events under their chunk; the chunk length actually in use.
inline std::string telemetry_text(const Window& window, const EpisodeView& episode, int rows = 40) {
  std::string out = fmt::format("task: {}\nchunk length in use: {} steps; steps used {} of {}\n", episode.instruction,
                                episode.chunk_steps, episode.steps_used, episode.step_budget);
  const int last = window.empty() ? 0 : window.chunks.back()->index;
  const int first_in_window = window.empty() ? 0 : window.chunks.front()->index;
  std::vector<ChunkPtr> chunks;
  for (const auto& c : episode.history)
    if (c->index <= last) chunks.push_back(c);
  if (chunks.empty()) chunks.assign(window.chunks.begin(), window.chunks.end());
  const std::size_t keep = static_cast<std::size_t>(std::max(rows, 1));
  const std::size_t older = chunks.size() > keep ? chunks.size() - keep : 0;
  if (older > 0) {
    double travel = 0;
    int closed = 0, opened = 0;
    for (std::size_t i = 0; i < older; ++i) {
      for (const auto& a : chunks[i]->arms) travel += a.achieved_travel_m;
      for (const auto& e : chunks[i]->gripper_events) (e.kind == GripperEventKind::closed ? closed : opened) += 1;
    }
    out += fmt::format("earlier chunks {}-{}: travel {:.2f} m, gripper closed {} and opened {} times\n",
                       chunks.front()->index, chunks[older - 1]->index, travel, closed, opened);
  }
  out += "chunk | steps | commanded dx dy dz [m] | travel [m] | gripper cmd | aperture start->end [mm] | force [N]\n";
  for (std::size_t i = older; i < chunks.size(); ++i) {
    const auto& chunk = chunks[i];
    const char* mark = chunk->index >= first_in_window ? "*" : " ";
    for (const auto& a : chunk->arms)
      out += fmt::format("{}{} | {}-{} | {:+.3f} {:+.3f} {:+.3f} | {:.3f} | {:+.0f} | {:.0f}->{:.0f} | {:.1f}\n", mark,
                         chunk->index, chunk->first_step, chunk->end_step, a.commanded_translation_m.x(),
                         a.commanded_translation_m.y(), a.commanded_translation_m.z(), a.achieved_travel_m,
                         a.gripper_command, a.aperture_start_mm, a.aperture_mm, a.max_contact_force_n);
    for (const auto& e : chunk->gripper_events)
      out += fmt::format("  event: gripper {} at step {}, aperture {:.0f} mm\n",
                         e.kind == GripperEventKind::closed ? "closed" : "opened", e.step, e.aperture_mm);
  }
  return out;
}

/// A montage ready for a prompt: the image as a data URL ("" when the chunks hold no frames) and the sentence that
/// says which row is which camera and which column which step.
struct MontageImage {
  std::string url;
  std::string caption;
};

/// The montage of chunks, labelled and encoded on `pool`, off the io_context thread.
template <class Clock>
task<result<MontageImage>> montage_data_url(asio::thread_pool& pool, Clock& clock, std::span<const ChunkPtr> chunks,
                                            const MontageLayout& layout, ImageFormat format, int jpeg_quality) {
  co_return co_await offload(pool, clock, [&]() -> result<MontageImage> {
    Montage montage = build_montage(chunks, layout);
    if (montage.image.empty()) return MontageImage{};
    draw_labels(montage);
    auto url = data_url(montage.image, format, jpeg_quality);
    if (!url) return unexpected{url.error()};
    return MontageImage{std::move(*url), montage_caption(montage)};
  });
}

namespace detail {
inline std::string_view trimmed(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t' || s.front() == '*')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r' || s.back() == '*')) s.remove_suffix(1);
  return s;
}
/// The score of a line "RISK: n" (0-10, nothing else on the line; markdown bold tolerated), or -1.
inline int risk_line(std::string_view line) {
  line = trimmed(line);
  if (line.rfind("RISK:", 0) != 0) return -1;
  const std::string_view value = trimmed(line.substr(5));
  if (value.empty() || value.size() > 2) return -1;
  int risk = 0;
  for (char c : value) {
    if (!std::isdigit(static_cast<unsigned char>(c))) return -1;
    risk = risk * 10 + (c - '0');
  }
  return risk <= 10 ? risk : -1;
}
}  // namespace detail

/// Reads the answer's last well-formed "RISK: n" line (a model that reasons aloud may write others before it)
/// and the "WHY: ..." line after it; <think> blocks are not part of the answer. The error quotes what came back.
inline result<Screening> parse_screening(std::string_view raw_reply) {
  const std::string answer = strip_thinking(raw_reply);
  const std::string_view reply = answer;
  const auto excerpt = [&] { return printable_excerpt(reply, 200); };  // cut on a UTF-8 boundary, no raw controls
  int risk = -1;
  std::size_t risk_end = 0;
  for (std::size_t at = 0; at <= reply.size();) {
    const std::size_t end = std::min(reply.find('\n', at), reply.size());
    if (const int r = detail::risk_line(reply.substr(at, end - at)); r >= 0) {
      risk = r;
      risk_end = end;
    }
    at = end + 1;
  }
  if (risk < 0) {
    if (reply.find("RISK:") == std::string_view::npos)
      return fail(errc::invalid_reply, fmt::format("no \"RISK:\" line in the screener's reply: \"{}\"", excerpt()));
    return fail(errc::invalid_reply,
                fmt::format("RISK must be an integer 0-10 on its own line in the screener's reply: \"{}\"", excerpt()));
  }
  Screening s;
  s.risk = risk;
  if (const auto why = reply.find("WHY:", risk_end); why != std::string_view::npos) {
    s.reason = printable_excerpt(detail::trimmed(reply.substr(why + 4, reply.find('\n', why) - why - 4)), 500);
  }
  if (s.reason.empty()) s.reason = "(the screener gave no reason)";
  return s;
}

struct ScreenerOptions {
  MontageLayout layout;  // cameras as rows, at most 10 columns
  ImageFormat format = ImageFormat::jpeg;
  int jpeg_quality = 85;
  int max_tokens = 120;
  duration deadline = std::chrono::seconds(60);  // one screening, retries included (then it fails closed: a flag)
  ContextLimits context;  // the preset's; the screener uses its telemetry rows (3 short / 40 Cosmos / 10 pi0.5)
};

/// Models the Screener concept. The montage is built and encoded on `pool`, off the io_context thread.
template <class Clock>
class VlmScreener {
 public:
  VlmScreener(ChatClient<Clock>& chat, Clock& clock, asio::thread_pool& pool, ScreenerOptions options = {})
      : chat_(chat), clock_(clock), pool_(pool), options_(std::move(options)) {}

  task<result<Screening>> screen(const Window& window, const EpisodeView& episode) {
    auto image = co_await montage_data_url(pool_, clock_, std::span<const ChunkPtr>(window.chunks), options_.layout,
                                           options_.format, options_.jpeg_quality);
    if (!image) co_return unexpected{image.error()};
    ChatRequest request;
    request.temperature = 0.0;
    request.max_tokens = options_.max_tokens;
    // (Messages are built member by member: g++ 12 miscompiles braced lists in coroutine bodies.)
    ChatMessage system;
    system.role = "system";
    system.parts.push_back(ContentPart::of_text(std::string(screener_instructions)));
    ChatMessage user;
    user.role = "user";
    user.parts.push_back(
        ContentPart::of_text(telemetry_text(window, episode, options_.context.telemetry_rows) + image->caption + "\n"));
    if (!image->url.empty()) user.parts.push_back(ContentPart::of_image(std::move(image->url)));
    request.messages.push_back(std::move(system));
    request.messages.push_back(std::move(user));
    const duration deadline = clock_.now() + options_.deadline;
    auto reply = co_await chat_.complete(std::move(request), {}, deadline);
    if (!reply) co_return unexpected{reply.error()};
    auto screening = parse_screening(reply->content);
    if (!screening) co_return screening;
    screening->usage = reply->usage;
    co_return screening;
  }

 private:
  ChatClient<Clock>& chat_;
  Clock& clock_;
  asio::thread_pool& pool_;
  ScreenerOptions options_;
};

static_assert(Screener<VlmScreener<RealClock>>);

}  // namespace spotter::vlm
