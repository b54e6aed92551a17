//! With the `mujoco` feature: records MUJOCO_DYNAMIC_LINK_DIR as a run path of this crate's
//! tests, so they find libmujoco without LD_LIBRARY_PATH (mujoco-rs links it).
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_some()
        && let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR")
    {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.to_string_lossy());
    }
}
