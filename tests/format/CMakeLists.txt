# Weight-file format tests (reader validation, writer, CRC32C, fuzz). All run under ASan/UBSan and qemu-aarch64.
add_executable(lewam_format_tests test_crc32c.cpp test_weight_file.cpp test_fuzz.cpp test_task_names.cpp tiny_file.cpp)
target_link_libraries(lewam_format_tests PRIVATE lewam_format GTest::gtest_main)
target_include_directories(lewam_format_tests PRIVATE ${PROJECT_SOURCE_DIR}/tests/common)  # temp_files.h
lewam_target_defaults(lewam_format_tests)
lewam_gtest(lewam_format_tests "format." "format;sanitize;arm64")
