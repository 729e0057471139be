hsdslam_module(pipeline DEPS hsdslam::sparse hsdslam::dense hsdslam::geometry
  TEST_DEPS hsdslam::synth hsdslam::io)
