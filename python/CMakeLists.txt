# The Python package `premamba` (python/premamba/*.py over the native module _premamba, built here
# from python/src/). The package is assembled in <build>/python/premamba; scripts/setup.sh puts
# <build>/python on Debian's python3 path (a premamba.pth in its site-packages).
file(GLOB PREMAMBA_PY_BINDING_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
pybind11_add_module(premamba_python MODULE ${PREMAMBA_PY_BINDING_SOURCES})
set(PREMAMBA_PY_PACKAGE ${PROJECT_BINARY_DIR}/python/premamba)
set_target_properties(premamba_python PROPERTIES
  OUTPUT_NAME _premamba
  LIBRARY_OUTPUT_DIRECTORY ${PREMAMBA_PY_PACKAGE})
target_include_directories(premamba_python PRIVATE ${PROJECT_SOURCE_DIR}/src)
target_link_libraries(premamba_python PRIVATE premamba)

file(GLOB PREMAMBA_PY_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/premamba/*.py)
set(PREMAMBA_PY_COPIES)
foreach(f ${PREMAMBA_PY_FILES})
  get_filename_component(name ${f} NAME)
  add_custom_command(OUTPUT ${PREMAMBA_PY_PACKAGE}/${name}
    COMMAND ${CMAKE_COMMAND} -E copy_if_different ${f} ${PREMAMBA_PY_PACKAGE}/${name}
    DEPENDS ${f})
  list(APPEND PREMAMBA_PY_COPIES ${PREMAMBA_PY_PACKAGE}/${name})
endforeach()
add_custom_target(premamba_python_files ALL DEPENDS ${PREMAMBA_PY_COPIES})
add_dependencies(premamba_python premamba_python_files)
