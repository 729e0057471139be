hsdslam_module(pipeline DEPS hsdslam::sparse hsdslam::dense hsdslam::depth hsdslam::eval
  hsdslam::io hsdslam::geometry nlohmann_json::nlohmann_json fmt::fmt spdlog::spdlog
  TEST_DEPS hsdslam::synth hsdslam::io)
