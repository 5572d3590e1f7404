//! The command line's reference in `docs/cli.md` is what the binary prints
//! (`vlaguard cli-reference`), so it cannot drift from the code; and every
//! command's `--help` carries an example.

use std::path::Path;
use std::process::Command;

#[test]
fn docs_cli_md_is_current_and_every_command_has_an_example() {
    let out = Command::new(env!("CARGO_BIN_EXE_vlaguard")).arg("cli-reference").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let generated = String::from_utf8(out.stdout).unwrap();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/cli.md");
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "docs/cli.md is not what the binary prints: run `cargo run -q -- cli-reference > docs/cli.md`"
    );
    // Each command's section (`## \`vlaguard ...\``) holds an example.
    let sections: Vec<&str> = generated.split("\n## ").skip(1).collect();
    assert!(sections.len() >= 25, "only {} commands in the reference", sections.len());
    for s in sections {
        let name = s.lines().next().unwrap_or_default();
        assert!(s.contains("Example: `vlaguard"), "{name} has no example in its help");
    }
}
