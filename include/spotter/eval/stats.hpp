#pragma once
// The statistics behind the tables: Wilson intervals on rates, a seeded paired bootstrap on differences, McNemar's
// exact test on paired outcomes, and ROC-AUC with ties counted 1/2.
#include <cstdint>
#include <optional>
#include <vector>

namespace spotter::eval {

struct Interval {
  double low = 0, high = 0;
};

/// The Wilson score interval of `successes` of `n` at 95% (z = 1.96), as fractions; {0, 1} when n is 0.
Interval wilson_interval(int successes, int n, double z = 1.959963984540054);

/// The two-sided exact McNemar test: the probability, under no difference, of discordant pairs at least as uneven as
/// `b` (won here, lost there) against `c` (the other way): 2 P[Binomial(b + c, 1/2) <= min(b, c)], at most 1.
double mcnemar_exact_p(int b, int c);

/// A mean and its percentile bootstrap interval (95%): `resamples` resamples of the values with replacement, drawn
/// from `seed` (mt19937_64); the interval is the 2.5th and 97.5th percentile of the resampled means.
struct Bootstrap {
  double mean = 0;
  Interval interval;
  int resamples = 0;
};
Bootstrap bootstrap_mean(const std::vector<double>& values, std::uint64_t seed, int resamples = 1000);

/// The area under the ROC curve of a score that should be higher for positives: the probability that a random
/// positive scores above a random negative, ties counting 1/2 (Mann-Whitney); nullopt without both classes.
std::optional<double> roc_auc(const std::vector<double>& positives, const std::vector<double>& negatives);

/// The ROC curve of "score >= threshold", from the highest threshold down: (0, 0) first, (1, 1) last; empty without
/// both classes.
struct RocPoint {
  double threshold = 0;  // +inf for the first point
  double tpr = 0, fpr = 0;
};
std::vector<RocPoint> roc_curve(const std::vector<double>& positives, const std::vector<double>& negatives);

}  // namespace spotter::eval
