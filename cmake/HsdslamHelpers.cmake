# Shared compile settings and the module convention: every module folder holds foo.h/foo.cc with
# foo_test.cc beside it. hsdslam_module() builds the .cc files into a library and the *_test.cc files
# into one test executable per module (fewer links keep CI fast).

include(GNUInstallDirs)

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
if(HSDSLAM_TSAN)
  if(HSDSLAM_SANITIZE)
    message(FATAL_ERROR "HSDSLAM_TSAN and HSDSLAM_SANITIZE cannot be combined (one runtime per binary)")
  endif()
  target_compile_options(hsdslam_options INTERFACE -fsanitize=thread -fno-omit-frame-pointer)
  target_link_options(hsdslam_options INTERFACE -fsanitize=thread)
endif()

# Exported only because the static libraries name it as a link-only dependency: a consumer gets
# none of its compile flags.
install(TARGETS hsdslam_options EXPORT hsdslamTargets)

function(hsdslam_module name)
  cmake_parse_arguments(ARG "" "" "DEPS;TEST_DEPS" ${ARGN})
  file(GLOB srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
  file(GLOB tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_test.cc)
  list(REMOVE_ITEM srcs ${tests} "")
  add_library(hsdslam_${name} ${srcs})
  add_library(hsdslam::${name} ALIAS hsdslam_${name})
  set_target_properties(hsdslam_${name} PROPERTIES EXPORT_NAME ${name})
  target_include_directories(hsdslam_${name} PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
    $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/hsdslam>)
  target_link_libraries(hsdslam_${name} PUBLIC ${ARG_DEPS} PRIVATE hsdslam_options)
  # cmake --install: the library and its headers (include/hsdslam/<module>/), exported as
  # hsdslam::<module> through hsdslamConfig.cmake.
  install(TARGETS hsdslam_${name} EXPORT hsdslamTargets ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
    LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
  file(GLOB headers CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.h)
  install(FILES ${headers} DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/hsdslam/${name})
  if(HSDSLAM_BUILD_TESTS AND tests)
    add_executable(${name}_tests ${tests})
    target_link_libraries(${name}_tests PRIVATE hsdslam_${name} ${ARG_TEST_DEPS} hsdslam_testing
      GTest::gtest_main hsdslam_options)
    # Test data beside the sources, found whatever the compiler makes of __FILE__.
    target_compile_definitions(${name}_tests PRIVATE HSDSLAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
    gtest_discover_tests(${name}_tests DISCOVERY_TIMEOUT 60
      PROPERTIES ENVIRONMENT "HSDSLAM_SHARED=${HSDSLAM_SHARED_DIR}")
  endif()
endfunction()
