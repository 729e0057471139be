# System tests that cross modules (real data, the hsdslam program itself) live here; unit tests
# live beside their code.
