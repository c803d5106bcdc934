// Bake libtorch's folder into the rpath so the binary runs without LD_LIBRARY_PATH.
include!("../scripts/rpath.rs");
