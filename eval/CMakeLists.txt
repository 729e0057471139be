hsdslam_module(eval DEPS hsdslam::io hsdslam::geometry ${OpenCV_LIBS} nlohmann_json::nlohmann_json fmt::fmt nanoflann::nanoflann TBB::tbb)
