# lewam_image: camera images from encoded bytes (PNG) to RGB ImageViews, with the checks lewam-infer applies.
# Shared by lewam-infer and the fuzz-image target so the fuzzer exercises exactly the CLI's decode path.
add_library(lewam_image STATIC src/image_io.cpp)
target_include_directories(lewam_image PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(lewam_image SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(lewam_image PUBLIC lewam_model ${OpenCV_LIBS})
lewam_target_defaults(lewam_image)
