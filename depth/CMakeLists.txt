hsdslam_module(depth DEPS hsdslam::io hsdslam::geometry ${OpenCV_LIBS} spdlog::spdlog TEST_DEPS hsdslam::eval hsdslam::synth)
