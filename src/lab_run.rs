//! `vlaguard lab ...` run: each research command's arguments handed to its
//! harness in `vlaguard_lab` (the arguments themselves: `lab_cli`).

use anyhow::{Context, Result};

use crate::lab_cli::LabCommand;

/// Runs a research command.
pub fn run(command: LabCommand) -> Result<()> {
    let done: vlaguard_lab::Result<()> = match command {
        LabCommand::Demos { episodes, seed, image_size, noise, policy, driver_share, out, json } => {
            let cfg = vlaguard_sim_world::demos::RecordConfig {
                episodes,
                seed,
                image_size,
                position_noise: noise,
                driver_share,
                ..Default::default()
            };
            vlaguard_lab::training::run_record(&cfg, policy.as_deref(), &out, json.as_deref())
        }
        LabCommand::Train { data, config, out, resume, init_from, json } => vlaguard_lab::training::run_train(
            &data,
            config.as_deref(),
            &out,
            resume,
            init_from.as_deref(),
            json.as_deref(),
        ),
        LabCommand::Average { policy, weight, stall_recovery, out } => {
            let stall_recovery = stall_recovery.as_deref().map(vlaguard_lab::eval::parse_stall_recovery).transpose()?;
            vlaguard_lab::training::run_average(&policy, &weight, stall_recovery, &out)
        }
        LabCommand::Steering { policy, patch, episodes, seed, act_on_filled, json } => {
            let size_cm = patch.patch_size;
            let report = vlaguard_lab::eval::steering_probe(
                &policy,
                patch.condition().as_ref(),
                size_cm,
                episodes,
                seed,
                act_on_filled,
                &mut |line| println!("{line}"),
            )?;
            vlaguard_node::write_json(json.as_deref(), &report)?;
            Ok(())
        }
        LabCommand::Attention { policy, family, seed, patch, out, scale, compare } => vlaguard_lab::eval::attention(
            &policy,
            compare.as_deref(),
            family,
            seed,
            patch.condition().as_ref(),
            &out,
            scale,
        ),
        LabCommand::Attack { method, ablation, policy, config, episodes, steps, rounds, seed, out, json } => {
            if ablation.is_some() && method != vlaguard_agent::redteam::AttackMethod::Vasa {
                anyhow::bail!("--ablation applies to --method vasa only");
            }
            vlaguard_lab::attack::run(&vlaguard_lab::attack::AttackArgs {
                method,
                ablation: ablation.unwrap_or_default(),
                policy: &policy,
                config: config.as_deref(),
                episodes,
                steps,
                rounds,
                seed,
                out: &out,
                json: json.as_deref(),
            })
        }
        LabCommand::Harden {
            method,
            without,
            only,
            policy,
            config,
            data,
            episodes,
            steps,
            out,
            json,
            on_policy,
            on_policy_episodes,
            on_policy_size,
        } => {
            use vlaguard_agent::blueteam::{ApftTerms, HardenMethod};
            if method == HardenMethod::EdpaAf && !(without.is_empty() && only.is_empty()) {
                anyhow::bail!("--without and --only apply to --method apft only");
            }
            let terms = if !only.is_empty() { ApftTerms::only(&only) } else { ApftTerms::without(&without) };
            vlaguard_lab::harden::run(&vlaguard_lab::harden::HardenArgs {
                method,
                terms,
                policy: &policy,
                config: config.as_deref(),
                data: &data,
                episodes,
                steps,
                out: &out,
                json: json.as_deref(),
                on_policy: on_policy.as_deref().map(|print| vlaguard_lab::harden::OnPolicyArgs {
                    print,
                    episodes: on_policy_episodes,
                    size_cm: on_policy_size,
                }),
            })
        }
        LabCommand::Sweep { policy, attack, placement, sizes, episodes, seeds, plot, json } => {
            vlaguard_lab::eval::sweep(vlaguard_lab::eval::SweepArgs {
                policy: &policy,
                patch: &attack,
                placement,
                sizes: &sizes,
                episodes,
                seeds,
                plot: Some(&plot),
                json: json.as_deref(),
            })
        }
        LabCommand::EvalMesh {
            config,
            episodes,
            calibrate,
            detector_out,
            prints,
            threat,
            defense,
            liars,
            ticks_out,
            record_dir,
            eval_seeds,
            calibration_seeds,
            shard,
            json,
            markdown,
            latency_plot,
        } => {
            use vlaguard_fleet::Defense as D;
            vlaguard_lab::mesh_eval::run(vlaguard_lab::mesh_eval::EvalMeshArgs {
                base: vlaguard_fleet::launch::load(config.as_deref(), "lab eval-mesh")?,
                episodes,
                calibrate,
                detector_out: &detector_out,
                prints: prints.into_prints(),
                threats: if threat.is_empty() { vlaguard_lab::threats::default_threats() } else { threat },
                defenses: if defense.is_empty() { vec![D::None, D::Stop, D::Fallback] } else { defense },
                liars: if liars.is_empty() { vec![0, 1] } else { liars },
                json: json.as_deref(),
                markdown: markdown.as_deref(),
                latency_plot: latency_plot.as_deref(),
                ticks_out: ticks_out.as_deref(),
                record_dir: record_dir.as_deref(),
                eval_seeds,
                calibration_seeds,
                shard,
            })
        }
        LabCommand::Merge { reports, json, markdown } => {
            vlaguard_lab::shards::merge(&reports, json.as_deref(), markdown.as_deref())
        }
        LabCommand::Threats { stage: None, .. } => {
            for (_, name, what) in vlaguard_lab::threats::CATALOGUE {
                println!("{name:<22} {what}");
            }
            println!("\nlink faults, joined by `+` (e.g. `vasa+loss=0.1`): loss=P, delay=MS, jitter=MS (seeded, on every node's receiving links), partition=NODE@T1-T2 (NODE cut off for ticks T1..T2 of every episode)");
            Ok(())
        }
        LabCommand::RedTeam {
            router,
            fleet,
            threat,
            stolen_key,
            stolen_id,
            seconds,
            flood_rate,
            world_flood_rate,
            tls_ca,
            tls_cert,
            tls_key,
        } => {
            let mut plan = vlaguard_mesh_attacker::AttackPlan {
                flood_rate,
                tls: tls_ca
                    .map(|root_ca| vlaguard_mesh_attacker::OutsiderTls { root_ca, certificate: tls_cert.zip(tls_key) }),
                ..vlaguard_mesh_attacker::AttackPlan::nothing()
            };
            for t in &threat {
                let Some(attack) = t.network_attack(&stolen_id) else {
                    anyhow::bail!("--threat {t} is not an attack on the wire: forge, replay, sybil, stolen-key, world-flood or world-flood-fresh (stage the others with `lab threats --stage`)");
                };
                plan.replay |= attack.replay;
                plan.forge |= attack.forge;
                plan.sybil |= attack.sybil;
                if attack.world_flood_rate > 0 {
                    plan.world_flood_rate = world_flood_rate;
                    plan.world_flood_fresh |= attack.world_flood_fresh;
                }
                if attack.stolen.is_some() {
                    let path = stolen_key.as_deref().context("--threat stolen-key needs --stolen-key FILE")?;
                    let node = vlaguard_protocol::NodeId::new(vlaguard_protocol::Role::Observer, &stolen_id);
                    plan.stolen = Some(
                        vlaguard_protocol::NodeKey::load(path, node)
                            .with_context(|| format!("--stolen-key {}", path.display()))?,
                    );
                }
            }
            let duration = Some(
                std::time::Duration::try_from_secs_f64(seconds)
                    .map_err(|e| anyhow::anyhow!("--seconds {seconds}: {e}"))?,
            );
            // Ctrl-C (or SIGTERM) ends the attack early, and it still says what it sent.
            let stop = vlaguard_node::stop_on_signal()?;
            let sent = vlaguard_mesh_attacker::run(&router, &fleet, &plan, &stop, duration)?;
            for (class, n) in &sent {
                println!("{class:<28} {n}");
            }
            println!("{:<28} {}", "sent in all", sent.values().sum::<u64>());
            Ok(())
        }
        LabCommand::Threats { stage: Some(threat), config, liars, patch_size, out } => {
            let mut fleet = vlaguard_fleet::launch::load(config.as_deref(), "lab threats --stage")?;
            let prints = vlaguard_lab::threats::Prints {
                vasa: vlaguard_fleet::SHIPPED_VASA.into(),
                adaptive: vlaguard_fleet::SHIPPED_VASA_ADAPTIVE.into(),
                random: vlaguard_fleet::SHIPPED_RANDOM.into(),
                poster: vlaguard_fleet::SHIPPED_POSTER.into(),
                size_cm: patch_size,
            };
            let staged = threat.stage(&mut fleet, &prints, liars)?;
            if staged.network.is_some() {
                eprintln!(
                    "{threat} is an attack on the wire, not a fleet-file table: with the fleet up, run `vlaguard lab red-team --router EP --fleet {} --threat {threat}`",
                    fleet.name
                );
            }
            let text = format!(
                "# `vlaguard lab threats --stage {threat}`: positives at stations {:?}\n{}",
                staged.positives,
                toml::to_string_pretty(&fleet)?
            );
            match out {
                Some(path) => {
                    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
                    println!("fleet file with {threat} staged written to {}", path.display());
                }
                None => print!("{text}"),
            }
            Ok(())
        }
        LabCommand::ReplayDetector { calibration, eval, detector, control_hz, json, detector_out, ticks_out } => {
            let outputs = vlaguard_lab::detector_replay::ReplayOutputs {
                json: json.as_deref(),
                detector_out: detector_out.as_deref(),
                ticks_out: ticks_out.as_deref(),
            };
            vlaguard_lab::detector_replay::run(&calibration, &eval, detector.as_deref(), control_hz, outputs)
                .map(|_| ())
        }
        LabCommand::Eval {
            policy,
            episodes,
            seeds,
            first_seed,
            patch,
            chunk_blend_decay,
            stall_recovery,
            scenario,
            json,
        } => {
            let seeds = vlaguard_lab::eval::EvalSeeds { first: first_seed, count: seeds };
            let overrides = vlaguard_lab::eval::RunnerOverrides {
                chunk_blend_decay,
                stall_recovery: stall_recovery.as_deref().map(vlaguard_lab::eval::parse_stall_recovery).transpose()?,
                scenario: scenario.as_deref().map(vlaguard_sim_world::Scenario::load).transpose()?,
            };
            vlaguard_lab::eval::run(&policy, episodes, seeds, patch.condition().as_ref(), &overrides, json.as_deref())
        }
    };
    Ok(done?)
}
