//! Build-script helper shared by every package whose binaries or tests link a
//! bootstrapped native library: it embeds an rpath so that nothing needs
//! `LD_LIBRARY_PATH` at run time.

use std::path::{Path, PathBuf};

/// Which bootstrapped native library a package's binaries load.
#[derive(Debug, Clone, Copy)]
pub enum NativeLib {
    /// libtorch (through `tch`); its folder comes from `LIBTORCH`.
    Torch,
    /// libmujoco (through `mujoco-rs`); its folder comes from `MUJOCO_DYNAMIC_LINK_DIR`.
    Mujoco,
}

impl NativeLib {
    fn env_var(self) -> &'static str {
        match self {
            NativeLib::Torch => "LIBTORCH",
            NativeLib::Mujoco => "MUJOCO_DYNAMIC_LINK_DIR",
        }
    }

    fn lib_dir(self, root: &Path) -> PathBuf {
        match self {
            NativeLib::Torch => root.join("lib"),
            NativeLib::Mujoco => root.to_path_buf(),
        }
    }
}

/// Emits `cargo:` lines adding an rpath for each library to this package's
/// binaries, tests and examples. Call it from `build.rs`.
///
/// A missing variable or folder is a warning, not an error: the linker's own
/// message then says what is wrong, and `scripts/bootstrap.sh` is the fix.
pub fn emit_rpaths(libs: &[NativeLib]) {
    for lib in libs {
        let var = lib.env_var();
        println!("cargo:rerun-if-env-changed={var}");
        let Some(root) = std::env::var_os(var) else {
            println!("cargo:warning={var} is not set: run scripts/bootstrap.sh");
            continue;
        };
        let dir = lib.lib_dir(Path::new(&root));
        match dir.canonicalize() {
            Ok(dir) => println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.display()),
            Err(e) => println!("cargo:warning={var} points at {} ({e}): run scripts/bootstrap.sh", dir.display()),
        }
    }
}
