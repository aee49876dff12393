# Top-level build: builds a generated controller (its library, self-test, benchmark and ECU
# task example) natively or, with -DCMAKE_TOOLCHAIN_FILE=cmake/toolchains/arm-cortex-a15.cmake,
# for the Cortex-A15 target. Generate first:
#   ecogear-codegen --model results/model --target arm --out gen
#   cmake -S . -B build -DECOGEAR_GENERATED_DIR=gen [-DCMAKE_TOOLCHAIN_FILE=...]
cmake_minimum_required(VERSION 3.16)
project(ecogear LANGUAGES C)

set(ECOGEAR_GENERATED_DIR "" CACHE PATH "folder written by ecogear-codegen")
if(NOT ECOGEAR_GENERATED_DIR OR NOT EXISTS "${ECOGEAR_GENERATED_DIR}/CMakeLists.txt")
  message(FATAL_ERROR "ECOGEAR_GENERATED_DIR: set it to a folder written by ecogear-codegen")
endif()
add_subdirectory("${ECOGEAR_GENERATED_DIR}" generated)
