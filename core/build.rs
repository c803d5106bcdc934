// Bake libtorch's folder into the rpath so binaries and tests run without LD_LIBRARY_PATH.
include!("../scripts/rpath.rs");
