hsdslam_module(geometry DEPS Eigen3::Eigen)
