# Speed benchmarks: the side-by-side speed table. Included from CMakeLists.txt.
# bench_speed: the C++ side of the table (bench/speed_table.sh runs it through
# bench/speed_table.py; docs/speed.md).
#catkin_lint: ignore uninstalled_target
add_executable(bench_speed bench/bench_speed.cpp)
target_link_libraries(bench_speed rcvc_depth_core)
# bench_train_step: one training step's time and its breakdown under the profiler
# (docs/speed.md, "Training step").
add_executable(bench_train_step bench/bench_train_step.cpp)
target_link_libraries(bench_train_step rcvc_depth_core)
# pose_diagnosis: what a checkpoint's PoseNet gets wrong (docs/training.md, "PoseNet had
# learnt no rotation").
add_executable(pose_diagnosis bench/pose_diagnosis.cpp)
target_link_libraries(pose_diagnosis rcvc_depth_core)
