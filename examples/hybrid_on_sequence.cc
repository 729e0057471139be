// The hybrid system on a sequence through the library API, as another program would use it:
//   hybrid_on_sequence SEQUENCE OUT_DIR [DEPTH_SOURCE (default gt)] [FRAMES (default all)]
// writes the same outputs as `hsdslam run` (trajectories, frames.csv, summary.json, map.ply).
#include <cstdlib>
#include <exception>
#include <iostream>
#include <memory>
#include <string>

#include "depth/depth_source.h"
#include "io/sequence.h"
#include "pipeline/hybrid_slam.h"
#include "pipeline/sequence_runner.h"
#include "pipeline/slam_systems.h"
#include "pipeline/stop_signal.h"

int main(int argc, char** argv) {
  using namespace hsdslam;
  if (argc < 3) {
    std::cerr << "usage: hybrid_on_sequence SEQUENCE OUT_DIR [DEPTH_SOURCE] [FRAMES]\n";
    return 2;
  }
  try {
    const pipeline::StopOnSignals stop;  // Ctrl-C: finish the frame, write the outputs
    const std::unique_ptr<io::Sequence> seq = io::OpenSequence(argv[1]);
    depth::DepthSourceOptions depth_options;
    depth_options.source = argc > 3 ? argv[3] : "gt";
    const std::unique_ptr<depth::DepthSource> depth = depth::MakeDepthSource(depth_options);
    depth->CheckSequence(*seq);

    pipeline::SequenceRunnerOptions run;
    run.out = argv[2];
    run.frames = argc > 4 ? std::stoul(argv[4]) : 0;
    const size_t end = pipeline::CheckedEndFrame(*seq, run.first, run.frames);

    pipeline::HybridSlamOptions options;  // the library's defaults, but depth trusted by its source
    options.sparse.depth_weight = pipeline::DefaultDepthWeight(depth_options.source);
    options.sparse.depth_edge_threshold = pipeline::DefaultDepthEdge(depth_options.source);
    options.Check();
    pipeline::VocabularyChoice vocabulary =
        pipeline::LoadOrTrainVocabulary("", *seq, run.first, end, 20, options.sparse.orb);
    pipeline::HybridSystem system(*seq, seq->Baseline(), std::move(vocabulary), options);
    const nlohmann::json summary =
        pipeline::SequenceRunner(*seq, *depth, run).Run(system, stop.flag());
    std::cout << summary["frames_with_pose"] << " of " << summary["frames"]
              << " frames with a pose";
    if (summary.contains("ate_se3_rmse_m"))
      std::cout << ", ATE " << summary["ate_se3_rmse_m"] << " m";
    std::cout << "\n";
    return summary["interrupted"].get<bool>() ? 130 : 0;
  } catch (const std::exception& e) {
    std::cerr << "error: " << e.what() << "\n";
    return 1;
  }
}
