//! Embeds an rpath to libtorch so tests, examples and binaries of this crate run without
//! LD_LIBRARY_PATH. torch-sys declares `links = "tch"` and prints `cargo:libtorch_lib=<dir>`,
//! which cargo hands to direct dependents as `DEP_TCH_LIBTORCH_LIB`.
fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
