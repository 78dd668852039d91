# Run at install (cmake --install): writes gproj_qp/_core_build.json next to the installed
# core with the versions it was built against and the SHA-256 of the installed library.
set(dir "${CMAKE_INSTALL_PREFIX}/gproj_qp")
file(SHA256 "${dir}/${GPROJ_SO}" digest)
file(SIZE "${dir}/${GPROJ_SO}" size)
file(WRITE "${dir}/_core_build.json"
  "{\"gproj_qp\": \"${GPROJ_VERSION}\", \"pinocchio\": \"${GPROJ_PINOCCHIO}\", "
  "\"compiler\": \"${GPROJ_COMPILER}\", "
  "\"build_type\": \"${GPROJ_BUILD_TYPE}\", \"library\": \"${GPROJ_SO}\", "
  "\"size\": ${size}, \"sha256\": \"${digest}\"}\n")
