# Google benchmarks, one executable per stage; results go into docs/BENCHMARKS.md.
