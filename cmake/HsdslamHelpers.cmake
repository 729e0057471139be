# Shared compile settings and the module convention: every module folder holds foo.h/foo.cc with
# foo_test.cc beside it. hsdslam_module() builds the .cc files into a library and the *_test.cc files
# into one test executable per module (fewer links keep CI fast).

add_library(hsdslam_options INTERFACE)
target_compile_options(hsdslam_options INTERFACE -Wall -Wextra -Wpedantic -Wshadow -Wnon-virtual-dtor
  -Wno-deprecated-enum-enum-conversion
  # GCC 12 reports false -Wrestrict positives inside libstdc++'s std::string at -O3 (GCC PR 105651).
  $<$<CXX_COMPILER_ID:GNU>:-Wno-restrict>)
if(HSDSLAM_WERROR)
  target_compile_options(hsdslam_options INTERFACE -Werror)
endif()
if(HSDSLAM_SANITIZE)
  target_compile_options(hsdslam_options INTERFACE -fsanitize=address,undefined -fno-omit-frame-pointer
    -fno-sanitize-recover=undefined)
  target_link_options(hsdslam_options INTERFACE -fsanitize=address,undefined)
endif()

function(hsdslam_module name)
  cmake_parse_arguments(ARG "" "" "DEPS;TEST_DEPS" ${ARGN})
  file(GLOB srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
  file(GLOB tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_test.cc)
  list(REMOVE_ITEM srcs ${tests} "")
  add_library(hsdslam_${name} ${srcs})
  add_library(hsdslam::${name} ALIAS hsdslam_${name})
  target_include_directories(hsdslam_${name} PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(hsdslam_${name} PUBLIC ${ARG_DEPS} PRIVATE hsdslam_options)
  if(HSDSLAM_BUILD_TESTS AND tests)
    add_executable(${name}_tests ${tests})
    target_link_libraries(${name}_tests PRIVATE hsdslam_${name} ${ARG_TEST_DEPS} hsdslam_testing
      GTest::gtest_main hsdslam_options)
    gtest_discover_tests(${name}_tests DISCOVERY_TIMEOUT 60
      PROPERTIES ENVIRONMENT "HSDSLAM_SHARED=${HSDSLAM_SHARED_DIR}")
  endif()
endfunction()
