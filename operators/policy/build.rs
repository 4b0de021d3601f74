//! Embeds an rpath to libtorch so tests, examples and binaries of this crate run without
//! LD_LIBRARY_PATH. torch-sys declares `links = "tch"` and prints `cargo:libtorch_lib=<dir>`,
//! which cargo hands to direct dependents as `DEP_TCH_LIBTORCH_LIB`.
//!
//! It also sets `cfg(has_cuda)` when this machine can run the CUDA tests (libtorch built with
//! CUDA and an NVIDIA device node present), so a test that needs a GPU is reported as ignored
//! elsewhere, not passed.
use std::path::Path;

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    println!("cargo::rustc-check-cfg=cfg(has_cuda)");
    let lib = std::env::var("DEP_TCH_LIBTORCH_LIB").ok();
    if let Some(dir) = &lib {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
    let cuda_torch = lib.is_some_and(|dir| Path::new(&dir).join("libtorch_cuda.so").exists());
    let device = Path::new("/dev/nvidia0").exists() || Path::new("/dev/nvidiactl").exists();
    if cuda_torch && device {
        println!("cargo:rustc-cfg=has_cuda");
    }
}
