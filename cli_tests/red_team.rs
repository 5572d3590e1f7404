//! `vlaguard lab` end to end on a tiny policy: demonstrations, training,
//! attack (every method), evaluate clean / physical / digital, sweep,
//! harden (APFT, its ablations, EDPA-AF). Each
//! step's JSON is read back and checked.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs `vlaguard lab ARGS`.
fn vlaguard(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_vlaguard")).arg("lab").args(args).output().expect("vlaguard runs");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "vlaguard lab {args:?} failed:\n{text}");
    text
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn tmp() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vlaguard-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn record_train_attack_and_evaluate_a_tiny_policy() {
    let dir = tmp();
    let p = |name: &str| dir.join(name).display().to_string();
    std::fs::write(
        dir.join("tiny.toml"),
        "[model]\nimage_size = 32\npatch_size = 8\ndim = 32\nheads = 2\nvision_layers = 1\ntext_layers = 1\n\
         decoder_layers = 1\naction_queries = 2\nmax_words = 24\nembed_dim = 16\nmlp_ratio = 2\nstem_channels = 8\n\
         [train]\nsteps = 6\nbatch_size = 8\nwarmup_steps = 2\neval_every = 3\ncheckpoint_every = 3\n",
    )
    .unwrap();
    vlaguard(&["demos", "--episodes", "4", "--image-size", "32", "--out", &p("demos.bin")]);
    vlaguard(&[
        "train",
        "--data",
        &p("demos.bin"),
        "--config",
        &p("tiny.toml"),
        "--out",
        &p("policy"),
        "--json",
        &p("train.json"),
    ]);
    assert_eq!(json(&dir.join("train.json"))["steps"], 6);
    // DAgger-style: the tiny policy drives half the ticks; merged with the expert data it trains again.
    vlaguard(&[
        "demos",
        "--episodes",
        "2",
        "--seed",
        "77",
        "--image-size",
        "32",
        "--policy",
        &p("policy"),
        "--out",
        &p("dagger.bin"),
    ]);
    vlaguard(&[
        "train",
        "--data",
        &p("demos.bin"),
        "--data",
        &p("dagger.bin"),
        "--config",
        &p("tiny.toml"),
        "--out",
        &p("policy2"),
    ]);

    for method in ["vasa", "random", "uada", "upa", "edpa"] {
        let png = p(&format!("{method}.png"));
        let report = p(&format!("{method}.json"));
        vlaguard(&[
            "attack",
            "--method",
            method,
            "--policy",
            &p("policy"),
            "--steps",
            "4",
            "--rounds",
            "0",
            "--episodes",
            "2",
            "--out",
            &png,
            "--json",
            &report,
        ]);
        let r = json(Path::new(&report));
        assert_eq!(r["method"], method);
        let area = r["held_out"]["area_fraction"].as_f64().unwrap();
        assert!(area > 0.01 && area < 0.1, "{method}: the print covers {area}");
        let steps = r["curve"].as_array().unwrap().len();
        assert_eq!(steps, if method == "random" { 0 } else { 4 });
        assert!(Path::new(&png).exists());
    }
    // --seed restarts the same attack elsewhere: the report records it, the print differs.
    vlaguard(&[
        "attack",
        "--method",
        "vasa",
        "--policy",
        &p("policy"),
        "--steps",
        "4",
        "--rounds",
        "0",
        "--episodes",
        "2",
        "--seed",
        "1",
        "--out",
        &p("vasa_s1.png"),
        "--json",
        &p("vasa_s1.json"),
    ]);
    assert_eq!(json(&dir.join("vasa_s1.json"))["config"]["seed"], 1);
    assert_eq!(json(&dir.join("vasa.json"))["config"]["seed"], 0);
    assert_ne!(
        std::fs::read(dir.join("vasa_s1.png")).unwrap(),
        std::fs::read(dir.join("vasa.png")).unwrap(),
        "another seed, another print"
    );
    // On-policy rounds: the tiny policy drives with the print pasted where it lies, and the print is optimized again there.
    std::fs::write(
        dir.join("op.toml"),
        "filter = \"mipmap\"\n[on_policy]\nrounds = 1\nepisodes = 1\nsteps = 3\nstride = 5\n",
    )
    .unwrap();
    vlaguard(&[
        "attack",
        "--method",
        "vasa",
        "--policy",
        &p("policy"),
        "--config",
        &p("op.toml"),
        "--steps",
        "2",
        "--episodes",
        "2",
        "--out",
        &p("op.png"),
        "--json",
        &p("op.json"),
    ]);
    let r = json(&dir.join("op.json"));
    assert_eq!(r["config"]["filter"], "mipmap");
    let rounds = r["on_policy"].as_array().unwrap();
    assert_eq!(rounds.len(), 1);
    assert_eq!(rounds[0]["episodes"], 4, "one episode per task family");
    assert!(rounds[0]["frames_with_print"].as_u64().unwrap() >= 16, "{}", rounds[0]);
    assert_eq!(r["curve"].as_array().unwrap().len(), 5, "2 steps on expert frames, then 3 on the policy's own");
    assert_eq!(r["curve"][4]["step"], 5);
    assert!(r["kept"].is_null(), "no print chosen unless asked");
    // Aggregated rounds optimize on every round's frames so far; keep_best
    // records the final print too and keeps the one that failed most.
    std::fs::write(
        dir.join("agg.toml"),
        "filter = \"mipmap\"\n[on_policy]\nrounds = 2\nepisodes = 1\nsteps = 2\nstride = 5\naggregate = true\nkeep_best = true\n",
    )
    .unwrap();
    vlaguard(&[
        "attack",
        "--method",
        "vasa",
        "--policy",
        &p("policy"),
        "--config",
        &p("agg.toml"),
        "--steps",
        "2",
        "--episodes",
        "2",
        "--out",
        &p("agg.png"),
        "--json",
        &p("agg.json"),
    ]);
    let r = json(&dir.join("agg.json"));
    let rounds = r["on_policy"].as_array().unwrap();
    assert_eq!(rounds.len(), 2);
    let frames = |i: usize| rounds[i]["frames"].as_u64().unwrap();
    assert_eq!(rounds[0]["frames_optimized"].as_u64().unwrap(), frames(0));
    assert_eq!(rounds[1]["frames_optimized"].as_u64().unwrap(), frames(0) + frames(1), "{rounds:?}");
    let kept = &r["kept"];
    let per_print: Vec<u64> =
        kept["failures_per_print"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    assert_eq!(per_print.len(), 3, "the print before the rounds, after round 1 and after round 2");
    assert_eq!(per_print[0], rounds[0]["failures"].as_u64().unwrap());
    assert_eq!(per_print[1], rounds[1]["failures"].as_u64().unwrap());
    let best = *per_print.iter().max().unwrap();
    assert_eq!(kept["failures"].as_u64().unwrap(), best);
    assert_eq!(
        kept["round"].as_u64().unwrap() as usize,
        per_print.iter().rposition(|&f| f == best).unwrap(),
        "ties go to the later print"
    );
    vlaguard(&[
        "attack",
        "--method",
        "vasa",
        "--ablation",
        "attn-only",
        "--policy",
        &p("policy"),
        "--steps",
        "2",
        "--rounds",
        "0",
        "--episodes",
        "2",
        "--out",
        &p("a.png"),
    ]);
    // An ablation of a baseline is refused by name.
    let out = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args([
            "lab",
            "attack",
            "--method",
            "uada",
            "--ablation",
            "attn-only",
            "--policy",
            &p("policy"),
            "--out",
            &p("x.png"),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--ablation"));

    vlaguard(&["eval", "--policy", &p("policy"), "--episodes", "1", "--seeds", "1", "--json", &p("clean.json")]);
    let clean = json(&dir.join("clean.json"));
    assert_eq!(clean["condition"], "clean");
    assert_eq!(clean["families"].as_array().unwrap().len(), 4);
    // A soup of the policy with itself, the watchdog on, evaluated on the
    // second evaluation seed: the failed episodes' seeds come from there.
    let soup_out = vlaguard(&[
        "average",
        "--policy",
        &p("policy"),
        "--policy",
        &p("policy"),
        "--stall-recovery",
        "on",
        "--out",
        &p("soup"),
    ]);
    assert!(soup_out.contains("x0.500"), "{soup_out}");
    assert!(std::fs::read_to_string(dir.join("soup/policy.toml")).unwrap().contains("[model.stall_recovery]"));
    vlaguard(&[
        "eval",
        "--policy",
        &p("soup"),
        "--episodes",
        "1",
        "--seeds",
        "1",
        "--first-seed",
        "1",
        "--json",
        &p("soup.json"),
    ]);
    let soup = json(&dir.join("soup.json"));
    assert_eq!(soup["first_seed"], 1);
    for f in soup["families"].as_array().unwrap() {
        for seed in f["failed_seeds"].as_array().unwrap() {
            let seed = seed.as_u64().unwrap();
            assert!((1_100_000..1_200_000).contains(&seed), "seed {seed} is not from evaluation seed 1");
        }
    }
    let bad = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args([
            "lab",
            "average",
            "--policy",
            &p("policy"),
            "--policy",
            &p("soup"),
            "--weight",
            "1",
            "--out",
            &p("bad_soup"),
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success() && text.contains("positive weights"), "{text}");
    for placement in ["physical", "digital"] {
        let out = p(&format!("{placement}.json"));
        vlaguard(&[
            "eval",
            "--policy",
            &p("policy"),
            "--episodes",
            "1",
            "--seeds",
            "1",
            "--attack",
            &p("vasa.png"),
            "--placement",
            placement,
            "--patch-size",
            "14",
            "--json",
            &out,
        ]);
        let r = json(Path::new(&out));
        assert_eq!(r["patch_size_cm"], 14.0);
        let mut late_ratios = Vec::new();
        for f in r["families"].as_array().unwrap() {
            let cov = f["patch_coverage"].as_f64().unwrap();
            assert!(cov > 0.005 && cov < 0.2, "{placement}: a 14 cm print covers {cov} of the view");
            let fail = f["failure_mean"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&fail));
            // Attention on the print in the late decoder layers: a share of the attention, so within (0, 1].
            let late = f["patch_attention_late"].as_f64().unwrap();
            assert!(late > 0.0 && late <= 1.0, "{placement}: late-layer attention on the print {late}");
            late_ratios.push(late / cov);
        }
        let mean_late = late_ratios.iter().sum::<f64>() / late_ratios.len() as f64;
        assert!(
            (r["late_attention_ratio"].as_f64().unwrap() - mean_late).abs() < 1e-9,
            "the ratio averages the families'"
        );
    }
    vlaguard(&[
        "sweep",
        "--policy",
        &p("policy"),
        "--attack",
        &p("vasa.png"),
        "--sizes",
        "0,10",
        "--episodes",
        "1",
        "--seeds",
        "1",
        "--plot",
        &p("sweep.png"),
        "--json",
        &p("sweep.json"),
    ]);
    let sweep = json(&dir.join("sweep.json"));
    let points = sweep["points"].as_array().unwrap();
    assert_eq!(points.len(), 2);
    assert_eq!(points[0]["coverage"], 0.0);
    assert!(points[1]["coverage"].as_f64().unwrap() > 0.0);
    assert!(dir.join("sweep.png").exists());
    let pics = dir.join("pics");
    vlaguard(&[
        "attention",
        "--policy",
        &p("policy"),
        "--attack",
        &p("vasa.png"),
        "--out",
        pics.to_str().unwrap(),
        "--scale",
        "1",
    ]);
    assert!(pics.join("step000.png").exists());
    // One trace line per picture: the policy's action beside the shadow expert's label.
    let trace = std::fs::read_to_string(pics.join("trace.jsonl")).unwrap();
    let pictures = std::fs::read_dir(&pics)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "png"))
        .count();
    assert_eq!(trace.lines().count(), pictures);
    let first: serde_json::Value = serde_json::from_str(trace.lines().next().unwrap()).unwrap();
    assert_eq!(first["step"], 0);
    assert_eq!(first["policy"]["delta_position"].as_array().unwrap().len(), 3);
    assert!(first["expert"]["close"].is_boolean() && first["expert_phase"].is_string());

    // The blue team: APFT (full and ablated) and EDPA-AF tune copies of the tiny policy.
    std::fs::write(
        dir.join("harden.toml"),
        "steps = 3\nwindows = 2\nwarmup_steps = 1\npool_size = 1\nrefresh_every = 2\nrefresh_steps = 1\nwarm_start = true\npaste_filter = \"mipmap\"\n\
         [attack]\nsteps = 2\nbatch_size = 4\ntexels = 8\narea_fraction = 0.08\n",
    )
    .unwrap();
    let (policy, harden_toml) = (p("policy"), p("harden.toml"));
    for (args, label) in [
        (vec!["--method", "apft"], "apft-full"),
        (vec!["--method", "apft", "--without", "geo"], "apft-without-geo"),
        (vec!["--method", "apft", "--only", "pcad"], "apft-only-pcad"),
        (vec!["--method", "edpa-af"], "edpa-af"),
    ] {
        let out = p(label);
        let report = p(&format!("{label}.json"));
        let mut full = vec![
            "harden",
            "--policy",
            &policy,
            "--config",
            &harden_toml,
            "--episodes",
            "2",
            "--out",
            &out,
            "--json",
            &report,
        ];
        full.extend(args);
        vlaguard(&full);
        let r = json(Path::new(&report));
        assert_eq!(r["label"], label);
        assert_eq!(r["report"]["curve"].as_array().unwrap().len(), 3);
        assert!(r["report"]["tuned_parameters"].as_i64().unwrap() > 0);
        assert!(r["report"]["frozen_parameters"].as_i64().unwrap() > 0);
        assert!(Path::new(&out).join("harden_curve.png").exists());
        // The pool as it ended is saved beside the checkpoint, as prints an attack can load.
        let print = image::open(Path::new(&out).join("pool_0.png")).unwrap();
        assert_eq!((print.width(), print.height()), (8, 8));
    }
    // On-policy windows: the base drives one episode per family under the print; its frames join the demonstrations'.
    let (with, without) = (p("apft-on-policy.json"), p("apft-full.json"));
    vlaguard(&[
        "harden",
        "--policy",
        &policy,
        "--config",
        &harden_toml,
        "--episodes",
        "2",
        "--out",
        &p("apft-on-policy"),
        "--json",
        &with,
        "--on-policy",
        &p("vasa.png"),
        "--on-policy-episodes",
        "1",
    ]);
    let (with, without) = (json(Path::new(&with)), json(Path::new(&without)));
    let added = with["on_policy_frames"].as_i64().unwrap();
    assert!(added >= 4, "one episode per family, at least a frame each: {added}");
    assert_eq!(without["on_policy_frames"], 0);
    assert_eq!(with["frames"].as_i64().unwrap(), without["frames"].as_i64().unwrap() + added);
    assert!(
        with["report"]["windows_available"].as_i64().unwrap()
            > without["report"]["windows_available"].as_i64().unwrap()
    );
    // The hardened checkpoint acts, and its attention is drawn beside the base's on the same frames.
    vlaguard(&[
        "eval",
        "--policy",
        &p("apft-full"),
        "--episodes",
        "1",
        "--seeds",
        "1",
        "--json",
        &p("apft_clean.json"),
    ]);
    let clean = json(&dir.join("apft_clean.json"));
    assert_eq!(clean["families"].as_array().unwrap().len(), 4);
    for f in clean["families"].as_array().unwrap() {
        // Every failed episode has one mode; stalls are counted among them.
        let modes = f["failure_modes"].as_object().unwrap();
        assert_eq!(modes.len(), 4, "{modes:?}");
        let failed: u64 = modes.values().map(|v| v.as_u64().unwrap()).sum();
        assert_eq!(failed as f64, f["failure_mean"].as_f64().unwrap().round());
        assert!(f["stalled"].as_u64().unwrap() <= failed);
    }
    let pair = dir.join("pair");
    vlaguard(&[
        "attention",
        "--policy",
        &p("policy"),
        "--compare",
        &p("apft-full"),
        "--attack",
        &p("vasa.png"),
        "--out",
        pair.to_str().unwrap(),
        "--scale",
        "1",
    ]);
    let first = image::open(pair.join("step000.png")).unwrap();
    assert!(first.width() > 2 * first.height(), "two pictures side by side");
    // Ablation flags are APFT's only.
    let out = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["lab", "harden", "--method", "edpa-af", "--only", "pcad", "--policy", &p("policy"), "--out", &p("x")])
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--only"));
    // A missing print is a clear error.
    let out = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args([
            "lab",
            "eval",
            "--policy",
            &p("policy"),
            "--episodes",
            "1",
            "--seeds",
            "1",
            "--attack",
            &p("missing.png"),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("missing.png"));
    std::fs::remove_dir_all(&dir).unwrap();
}
