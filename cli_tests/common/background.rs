//! A fleet started in the background, for the binaries that join one
//! (`mod background;` beside `mod common;`).

/// `vlaguard fleet up ARGS` started in the background, and the router it
/// names (its stdout kept drained).
pub fn fleet_up_in_background(args: &[&str]) -> (std::process::Child, String) {
    use std::io::{BufRead, BufReader};
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["fleet", "up"])
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let router = lines
        .by_ref()
        .map_while(|l| l.ok())
        .find_map(|l| l.split("router on ").nth(1).and_then(|r| r.split(';').next()).map(str::to_owned))
        .expect("fleet up names its router");
    std::thread::spawn(move || lines.for_each(drop));
    (child, router)
}
