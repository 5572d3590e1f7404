//! Helpers of the `vlaguard` binary's end-to-end tests.
// Each test binary includes this module and uses its own share of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// `p` in this repository.
pub fn repo(p: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p).display().to_string()
}

/// Runs `vlaguard ARGS` from this repository's root: whether it succeeded,
/// and what it printed (stdout, then stderr).
pub fn vlaguard(args: &[&str]) -> (bool, String) {
    let run = Command::new(env!("CARGO_BIN_EXE_vlaguard")).current_dir(repo("")).args(args).output().unwrap();
    (run.status.success(), format!("{}{}", String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr)))
}

/// A fresh folder for the test `tag` of this process.
pub fn tmp(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vlaguard-fleet-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A fleet file `name` at `dir/file`: seed 3, the shipped policy and
/// detector, defense `stop`, `robots` robots and three observers, with
/// `vasa_on_r1` the shipped VASA print on r1's table; `settings` are more
/// top-level lines (`episodes = 1\nmax_ticks = 40`), `tail` more tables (cells).
pub fn fleet_file_with(
    dir: &Path,
    file: &str,
    name: &str,
    settings: &str,
    robots: u32,
    vasa_on_r1: bool,
    tail: &str,
) -> PathBuf {
    let path = dir.join(file);
    let print = if vasa_on_r1 {
        format!("[[attack]]\nstation = 1\npatch = \"{}\"\n", repo("models/patches/vasa_base.png"))
    } else {
        String::new()
    };
    let text = format!(
        "name = \"{name}\"\nseed = 3\n{settings}\npolicy = \"{}\"\ndetector = \"{}\"\ndefense = \"stop\"\n\
         [scenario]\nrobots = {robots}\n\
         [[observer]]\nid = \"o0\"\ncamera = \"overhead0\"\n[[observer]]\nid = \"o1\"\ncamera = \"overhead1\"\n\
         [[observer]]\nid = \"o2\"\ncamera = \"overhead2\"\n{print}{tail}",
        repo("models/base"),
        repo("configs/detector.toml"),
    );
    std::fs::write(&path, text).unwrap();
    path
}

/// A two-robot fleet file `DIR/NAME.toml` of fleet `name`, its `episodes`
/// line (may be empty) and `max_ticks`: the fleet CLI tests' own.
pub fn two_robot_fleet(dir: &Path, name: &str, episodes: &str, max_ticks: u64) -> PathBuf {
    let settings = format!("{episodes}\nmax_ticks = {max_ticks}");
    fleet_file_with(dir, &format!("{name}.toml"), name, &settings, 2, true, "")
}
