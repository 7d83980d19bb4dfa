# Speed benchmarks (issue 8): the side-by-side speed table. Included from CMakeLists.txt.
# bench_speed: the C++ side of the table (bench/speed_table.sh runs it through
# bench/speed_table.py; docs/speed.md).
add_executable(bench_speed bench/bench_speed.cpp)
target_link_libraries(bench_speed rcvc_depth_core)
