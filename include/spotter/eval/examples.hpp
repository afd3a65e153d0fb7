#pragma once
// The example bank on disk: reading and validating exemplar folders, building them from a learning run's results
// (`spotter examples build`), and a person's approval (`spotter examples approve`). The format and the selection
// are in spotter/lessons/exemplar.hpp.
#include <filesystem>
#include <string>
#include <vector>

#include "spotter/core/error.hpp"
#include "spotter/eval/config.hpp"
#include "spotter/lessons/exemplar.hpp"

namespace spotter::eval {

/// One exemplar folder; errors read "FOLDER/exemplar.md:LINE: FIELD: what is wrong" (an image file named by the
/// front matter that is missing, or more than 12 of them, are errors too).
result<lessons::Exemplar> read_exemplar(const std::filesystem::path& folder);
/// The text of exemplar.md; read_exemplar of a folder holding it and its images gives the exemplar back.
std::string format_exemplar(const lessons::Exemplar& exemplar);

struct BankReport {
  std::vector<lessons::Exemplar> exemplars;  // by id
  std::vector<std::string> problems;
  std::string digest;  // of every file's bytes ("" for an empty bank)
};
/// A bank is read whole when the config loads: its images may total at most this much (the shipped one: 1.9 MB).
inline constexpr std::size_t max_bank_image_bytes = 64u << 20;
/// Every subfolder of `dir` holding an exemplar.md; refused whole when the images exceed max_bank_image_bytes.
BankReport load_bank(const std::filesystem::path& dir);
/// load_bank, failing with every problem listed.
result<BankReport> read_bank(const std::filesystem::path& dir);

struct BuildReport {
  std::size_t candidates = 0;        // episodes the policy alone failed and one repair fixed
  std::vector<std::string> written;  // exemplar folders (unapproved)
  std::vector<std::string> kept;     // folders already approved by a person: left as they are
};
/// Builds exemplars from a results directory of the policy alone and a Spotter arm on learning episodes: those the
/// policy alone failed and exactly one repair fixed, scored for being short and clear, the best `per_task` of each
/// task. Refuses a directory whose manifest names no learning set, and any line whose scene is an evaluation
/// episode's (check_learning_set: the built-in evaluation set, `config.run.set`, `evaluation_sets`).
result<BuildReport> build_examples(const EvalConfig& config, const std::string& results_dir, const std::string& bank,
                                   int per_task = 1, const std::vector<std::string>& evaluation_sets = {});
/// Marks an exemplar approved by `by` (a person's name).
result<void> approve_example(const std::string& bank, const std::string& id, const std::string& by);

}  // namespace spotter::eval
