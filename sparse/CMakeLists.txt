hsdslam_module(sparse DEPS hsdslam::io hsdslam::geometry ${OpenCV_LIBS} TBB::tbb Ceres::ceres)
