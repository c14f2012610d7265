# One folder per CLI: infer (lewam-infer), bench (lewam-bench, lewam-kernel-bench), run (lewam-run), replay
# (lewam-replay). Added after every library they link.
add_subdirectory(infer)
add_subdirectory(bench)
add_subdirectory(run)
add_subdirectory(replay)
