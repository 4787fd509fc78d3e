# CMake build of the pacgen controller paper_input_nlp (same flags as the Makefile).
cmake_minimum_required(VERSION 3.13)
project(paper_input_nlp C)
set(CMAKE_C_STANDARD 99)
if(NOT CMAKE_CROSSCOMPILING)   # a microcontroller (toolchain-<target>.cmake) gets no -fPIC
  set(CMAKE_POSITION_INDEPENDENT_CODE ON)
endif()
set(CMAKE_C_VISIBILITY_PRESET hidden)
set(OWN paper_input_nlp.c paper_input_nlp_sim.c)
set(GEN paper_input_nlp_casadi.c paper_input_nlp_st_stages.c)
set_source_files_properties(${OWN} PROPERTIES COMPILE_OPTIONS "-Wall;-Wextra;-Werror")
# generated CasADi/OSQP sources: their warnings under -Wextra are silenced per file
set_source_files_properties(${GEN} PROPERTIES COMPILE_OPTIONS "-Wall;-Wextra;-Wno-unused-parameter;-Wno-unused-variable;-Wno-unused-but-set-variable;-Wno-unused-function;-Wno-sign-compare;-Wno-maybe-uninitialized")
add_compile_definitions(_POSIX_C_SOURCE=199309L)
include_directories(${CMAKE_CURRENT_SOURCE_DIR} )
add_library(paper_input_nlp_static STATIC ${OWN} ${GEN})
set_target_properties(paper_input_nlp_static PROPERTIES OUTPUT_NAME paper_input_nlp)
if(NOT CMAKE_CROSSCOMPILING)   # the shared library and the example program (stdio) on the host only
  add_library(paper_input_nlp SHARED ${OWN} ${GEN})
  target_link_libraries(paper_input_nlp m)
  add_executable(paper_input_nlp_main main.c)
  target_link_libraries(paper_input_nlp_main paper_input_nlp_static m)
endif()
