// Shared by the build scripts of every crate that links libtorch (through `include!`):
// torch-sys only adds a link search path, so without an rpath the loader would need
// LD_LIBRARY_PATH. The folder is the one torch-sys linked against (LIBTORCH).
fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Ok(libtorch) = std::env::var("LIBTORCH") {
        let lib = std::path::Path::new(&libtorch).join("lib");
        let lib = lib.canonicalize().unwrap_or(lib);
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }
}
