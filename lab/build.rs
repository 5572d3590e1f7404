fn main() {
    use vlaguard_build_support::{emit_rpaths, NativeLib};
    emit_rpaths(&[NativeLib::Torch, NativeLib::Mujoco]);
    // The commit evaluation reports name, so shards of one sweep can be
    // checked to be one build (`lab merge`).
    let commit = std::process::Command::new("git")
        .args(["describe", "--always", "--dirty", "--abbrev=12"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_owned())
        .unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=VLAGUARD_COMMIT={commit}");
    for f in ["../.git/HEAD", "../.git/index", "../.git/refs/heads"] {
        println!("cargo:rerun-if-changed={f}");
    }
}
