#pragma once
// The seam figures of an episode (SeamStats): every executed policy chunk's rows go in, in order; a repair between
// two chunks breaks the sequence (the arm moved under the repair's control, not the policy's).
#include <Eigen/Core>
#include <algorithm>
#include <vector>

#include "spotter/runtime/episode_result.hpp"

namespace spotter::runtime {

class SeamMeter {
 public:
  /// The rows a policy chunk executed (7 columns per arm; column 6 of each arm, its gripper, is left out).
  void executed(const Eigen::MatrixXd& rows) {
    if (rows.rows() == 0) return;
    const Eigen::MatrixXd motion = motion_columns(rows);
    for (Eigen::Index t = 1; t < motion.rows(); ++t)
      inside_change_.push_back((motion.row(t) - motion.row(t - 1)).norm());
    for (Eigen::Index t = 2; t < motion.rows(); ++t)
      inside_jerk_.push_back((motion.row(t) - 2 * motion.row(t - 1) + motion.row(t - 2)).norm());
    if (last_.rows() > 0 && last_.cols() == motion.cols()) {
      const Eigen::Index end = last_.rows() - 1;
      jumps_.push_back((motion.row(0) - last_.row(end)).norm());
      double jerk = 0;
      int terms = 0;
      if (end >= 1) jerk += (motion.row(0) - 2 * last_.row(end) + last_.row(end - 1)).norm(), ++terms;
      if (motion.rows() >= 2) jerk += (motion.row(1) - 2 * motion.row(0) + last_.row(end)).norm(), ++terms;
      if (terms > 0) jerks_.push_back(jerk / terms);
    }
    last_ = motion.bottomRows(std::min<Eigen::Index>(2, motion.rows()));
    last_action_ = rows.row(rows.rows() - 1);
  }
  /// A repair moved the arm: the next chunk does not meet this one.
  void broken() {
    last_.resize(0, 0);
    last_action_.resize(0);
  }
  /// The last action the policy's previous chunk executed (empty: none, or a repair came between).
  const Eigen::RowVectorXd& last_action() const noexcept { return last_action_; }

  SeamStats stats() const {
    SeamStats s;
    s.seams = static_cast<int>(jumps_.size());
    for (double j : jumps_) s.jump_mean += j / static_cast<double>(jumps_.size()), s.jump_max = std::max(s.jump_max, j);
    for (double j : jerks_) s.jerk_mean += j / static_cast<double>(jerks_.size());
    s.inside_change_median = median(inside_change_);
    s.inside_jerk_median = median(inside_jerk_);
    return s;
  }

 private:
  static Eigen::MatrixXd motion_columns(const Eigen::MatrixXd& rows) {
    std::vector<Eigen::Index> keep;
    for (Eigen::Index c = 0; c < rows.cols(); ++c)
      if (c % 7 != 6) keep.push_back(c);
    Eigen::MatrixXd out(rows.rows(), static_cast<Eigen::Index>(keep.size()));
    for (std::size_t k = 0; k < keep.size(); ++k) out.col(static_cast<Eigen::Index>(k)) = rows.col(keep[k]);
    return out;
  }
  static double median(std::vector<double> v) {
    if (v.empty()) return 0;
    const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
    std::nth_element(v.begin(), mid, v.end());
    if (v.size() % 2 == 1) return *mid;
    return (*mid + *std::max_element(v.begin(), mid)) / 2;
  }

  Eigen::MatrixXd last_;  // the previous chunk's last two rows (motion columns)
  Eigen::RowVectorXd last_action_;
  std::vector<double> inside_change_, inside_jerk_, jumps_, jerks_;
};

}  // namespace spotter::runtime
