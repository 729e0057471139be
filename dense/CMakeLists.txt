hsdslam_module(dense DEPS hsdslam::io hsdslam::geometry ${OpenCV_LIBS} TBB::tbb Ceres::ceres)
