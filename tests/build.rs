// Bake libtorch's folder into the rpath so the test binaries run without LD_LIBRARY_PATH.
include!("../scripts/rpath.rs");
