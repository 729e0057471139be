hsdslam_module(io DEPS hsdslam::geometry ${OpenCV_LIBS} TEST_DEPS TBB::tbb)
