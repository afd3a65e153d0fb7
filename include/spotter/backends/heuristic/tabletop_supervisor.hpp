#pragma once
// A no-network supervisor for the embedded world: a screener that scores risk from telemetry, gripper events and
// the wrist cameras, and a judge that confirms a missed grasp, a missed handle, a pull let go of short, a drop or a
// wrong object from sensor evidence only (telemetry and camera images; it never reads simulator state or the
// oracle), on each arm (the instruction's clause per arm gives its target), and repairs it with primitives of that
// arm in up to three segments: put a wrong object down or back off (retreat to a recorded hover pose, or lift),
// open, move above the pixel of the target's colour (the executor back-projects it with depth) and stop for a
// look; when the 5 cm cap clipped the approach, go on through moves within reach of recorded or visited
// positions; aim with the arm's wrist camera, descend to a height taken from that depth, close, lift (an object)
// or hold (a handle), hand back. It states an expectation and checks it in the verification window; after a
// failed expectation it tries a different kind of repair (the grasp turned). On a task whose instruction names no
// colour (closing the drawer) it says ok.
#include "spotter/backends/heuristic/telemetry_screener.hpp"
#include "spotter/backends/heuristic/vision_judge.hpp"
