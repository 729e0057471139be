hsdslam_module(synth DEPS hsdslam::io hsdslam::geometry ${OpenCV_LIBS} TBB::tbb embree nlohmann_json::nlohmann_json TEST_DEPS TBB::tbb)
