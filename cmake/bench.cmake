# Speed benchmarks (issue 8): the side-by-side speed table. Included from CMakeLists.txt.
