// The statistics behind the tables.
#include "spotter/eval/stats.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>

namespace spotter::eval {

Interval wilson_interval(int successes, int n, double z) {
  if (n <= 0) return {0, 1};
  const double p = static_cast<double>(successes) / n, z2 = z * z, nn = n;
  const double centre = (p + z2 / (2 * nn)) / (1 + z2 / nn);
  const double half = z / (1 + z2 / nn) * std::sqrt(p * (1 - p) / nn + z2 / (4 * nn * nn));
  return {std::max(0.0, centre - half), std::min(1.0, centre + half)};
}

double mcnemar_exact_p(int b, int c) {
  const int n = b + c, k = std::min(b, c);
  if (n == 0) return 1.0;
  // In logs: 0.5^n underflows a double from n = 1075 on.
  double tail = 0;
  for (int i = 0; i <= k; ++i)
    tail += std::exp(std::lgamma(n + 1.0) - std::lgamma(i + 1.0) - std::lgamma(n - i + 1.0) - n * std::log(2.0));
  return std::min(1.0, 2 * tail);
}

Bootstrap bootstrap_mean(const std::vector<double>& values, std::uint64_t seed, int resamples) {
  Bootstrap b;
  b.resamples = resamples;
  if (values.empty() || resamples < 1) return b;
  double sum = 0;
  for (double v : values) sum += v;
  const double n = static_cast<double>(values.size());
  b.mean = sum / n;
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<std::size_t> pick(0, values.size() - 1);
  std::vector<double> means;
  means.reserve(static_cast<std::size_t>(resamples));
  for (int r = 0; r < resamples; ++r) {
    double total = 0;
    for (std::size_t i = 0; i < values.size(); ++i) total += values[pick(rng)];
    means.push_back(total / n);
  }
  std::sort(means.begin(), means.end());
  // The 2.5th and 97.5th percentiles: of 1,000 sorted means, the 26th and the 975th.
  const auto low = static_cast<std::size_t>(std::floor(0.025 * resamples));
  const auto high = static_cast<std::size_t>(std::max(1.0, std::ceil(0.975 * resamples))) - 1;
  b.interval = {means[low], means[high]};
  return b;
}

std::optional<double> roc_auc(const std::vector<double>& positives, const std::vector<double>& negatives) {
  if (positives.empty() || negatives.empty()) return std::nullopt;
  double wins = 0;
  for (double p : positives)
    for (double q : negatives) wins += p > q ? 1.0 : p == q ? 0.5 : 0.0;
  return wins / (static_cast<double>(positives.size()) * static_cast<double>(negatives.size()));
}

std::vector<RocPoint> roc_curve(const std::vector<double>& positives, const std::vector<double>& negatives) {
  if (positives.empty() || negatives.empty()) return {};  // a rate of an empty class is undefined
  std::vector<double> thresholds(positives);
  thresholds.insert(thresholds.end(), negatives.begin(), negatives.end());
  std::sort(thresholds.begin(), thresholds.end(), std::greater<>());
  thresholds.erase(std::unique(thresholds.begin(), thresholds.end()), thresholds.end());
  const auto rate = [](const std::vector<double>& v, double t) {
    if (v.empty()) return 0.0;
    return static_cast<double>(std::count_if(v.begin(), v.end(), [t](double x) { return x >= t; })) /
           static_cast<double>(v.size());
  };
  std::vector<RocPoint> curve{{std::numeric_limits<double>::infinity(), 0, 0}};
  for (double t : thresholds) curve.push_back({t, rate(positives, t), rate(negatives, t)});
  if (curve.back().tpr != 1 || curve.back().fpr != 1) curve.push_back({-std::numeric_limits<double>::infinity(), 1, 1});
  return curve;
}

}  // namespace spotter::eval
