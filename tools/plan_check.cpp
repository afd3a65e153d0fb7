// spotter-plan-check: validate a judge reply or a plan file the way the runtime will, and show either the
// normalized plan or every error, in the words the judge would get back.
//
//   spotter-plan-check [--as decision|verification|review|plan] [--cameras left:256x256,right:256x256,...]
//                      [--arms N] [--workspace x0,y0,z0,x1,y1,z1] FILE|-
//   spotter-plan-check --interface | --schema     print the primitive interface text / the step JSON Schema
#include <spotter/io/read_file.hpp>
#include <spotter/primitives/plan_parse.hpp>

#include <cstdio>
#include <sstream>
#include <string>
#include <string_view>

namespace {

int usage(const char* self, std::FILE* to = stderr, int code = 2) {
  std::fprintf(to,
               "usage: %s [--as decision|verification|review|plan] [--cameras NAME:WxH,...] [--arms N]\n"
               "          [--workspace x0,y0,z0,x1,y1,z1] FILE|-\n"
               "       %s --interface | --schema\n",
               self, self);
  return code;
}

bool parse_cameras(std::string_view list, spotter::PlanRules& rules) {
  rules.cameras.clear();
  std::stringstream in{std::string(list)};
  std::string item;
  while (std::getline(in, item, ',')) {
    spotter::CameraInfo camera;
    const auto colon = item.find(':');
    const auto x = item.find('x', colon == std::string::npos ? 0 : colon);
    if (colon == std::string::npos || x == std::string::npos) return false;
    camera.name = item.substr(0, colon);
    try {
      camera.width = std::stoi(item.substr(colon + 1, x - colon - 1));
      camera.height = std::stoi(item.substr(x + 1));
    } catch (...) {
      return false;
    }
    if (camera.name.empty() || camera.width <= 0 || camera.height <= 0) return false;
    rules.cameras.push_back(camera);
  }
  return !rules.cameras.empty();
}

bool parse_workspace(std::string_view text, spotter::PlanRules& rules) {
  double v[6];
  std::stringstream in{std::string(text)};
  for (double& x : v) {
    std::string item;
    if (!std::getline(in, item, ',')) return false;
    try {
      x = std::stod(item);
    } catch (...) {
      return false;
    }
  }
  rules.workspace = Eigen::AlignedBox3d(Eigen::Vector3d(v[0], v[1], v[2]), Eigen::Vector3d(v[3], v[4], v[5]));
  return !rules.workspace->isEmpty();
}

}  // namespace

int main(int argc, char** argv) {
  spotter::PlanRules rules;
  rules.cameras = {{"left", 256, 256}, {"right", 256, 256}, {"wrist", 256, 256}};
  std::string as = "decision";
  std::string path;
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    auto next = [&]() -> std::string_view { return i + 1 < argc ? argv[++i] : ""; };
    if (arg == "--help" || arg == "-h") {
      return usage(argv[0], stdout, 0);
    } else if (arg == "--interface") {
      std::fputs(spotter::primitive_interface_text(rules).c_str(), stdout);
      return 0;
    } else if (arg == "--schema") {
      std::puts(spotter::step_json_schema(rules).c_str());
      return 0;
    } else if (arg == "--as") {
      as = next();
    } else if (arg == "--cameras") {
      if (!parse_cameras(next(), rules)) return std::fprintf(stderr, "--cameras: expected NAME:WxH,...\n"), 2;
    } else if (arg == "--arms") {
      rules.arms = std::atoi(std::string(next()).c_str());
      if (rules.arms < 1 || rules.arms > 2) return std::fprintf(stderr, "--arms: 1 or 2\n"), 2;
    } else if (arg == "--workspace") {
      if (!parse_workspace(next(), rules)) return std::fprintf(stderr, "--workspace: expected x0,y0,z0,x1,y1,z1\n"), 2;
    } else if (path.empty() && (arg == "-" || arg[0] != '-')) {
      path = arg;
    } else {
      return usage(argv[0]);
    }
  }
  if (path.empty()) return usage(argv[0]);
  auto read = spotter::io::read_text(path, 1u << 20);  // a reply is at most 1 MiB, like the runtime's limit
  if (!read) return std::fprintf(stderr, "%s\n", read.error_value().message.c_str()), 2;
  const std::string& text = *read;

  auto report = [](const spotter::error& e) {
    std::printf("REJECTED: %s\n", e.message.c_str());
    return 1;
  };
  if (as == "plan") {
    auto value = spotter::json::parse(text);
    if (!value) return report(value.error_value());
    auto plan = spotter::parse_plan(*value, rules);
    if (!plan) return report(plan.error_value());
    std::printf("OK plan %s\n", spotter::to_json(*plan).c_str());
  } else if (as == "review") {
    auto review = spotter::parse_review(text, rules);
    if (!review) return report(review.error_value());
    std::printf("OK review %s plan %s\n", std::string(spotter::to_string(review->verdict)).c_str(),
                spotter::to_json(review->next).c_str());
  } else if (as == "decision" || as == "verification") {
    const auto mode = as == "decision" ? spotter::JudgeMode::decision : spotter::JudgeMode::verification;
    auto decision = spotter::parse_decision(text, mode, rules);
    if (!decision) return report(decision.error_value());
    std::printf("OK %s plan %s\n", std::string(spotter::to_string(decision->verdict)).c_str(),
                spotter::to_json(decision->plan).c_str());
    if (!decision->expectation.empty())
      std::printf("expectation: %s\n", spotter::printable_excerpt(decision->expectation, 2000).c_str());
  } else {
    return usage(argv[0]);
  }
  return 0;
}
