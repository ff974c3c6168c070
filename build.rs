//! Link-time settings for libtorch (found by torch-sys): an rpath to its library folder,
//! so `grtp` runs without `LD_LIBRARY_PATH`, and, when libtorch has CUDA, an explicit
//! link of `libtorch_cuda` (with `--as-needed` it would be dropped and the GPU unseen).

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        return;
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    if std::path::Path::new(&lib).join("libtorch_cuda.so").exists() {
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed,-ltorch_cuda,--as-needed");
    }
}
