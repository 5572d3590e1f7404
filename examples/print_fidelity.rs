//! How closely the attacks' paste of a print matches the print rendered
//! lying on the table, over 8 episode seeds: mean absolute error inside the
//! print and a per-channel linear fit (rendered = gain x pasted + bias), for
//! the bilinear paste, the mipmapped paste (`filter = "mipmap"`, which
//! [`MIP_BIAS`](vlaguard_agent::redteam::patch::MIP_BIAS) tunes) and a
//! bilinear paste of a 4x coarser print; `flat` renders flat prints of known
//! colours instead (the lighting's gain). With DIR, side-by-side pictures
//! (rendered left, pasted right) of the first three seeds.
//!
//! `cargo run --release --example print_fidelity -- PRINT.png [CM] [DIR]` or `-- flat`

use anyhow::{Context, Result};
use vlaguard_agent::policy::checkpoint::images_to_tensor;
use vlaguard_agent::redteam::{apply_filtered, PatchTexture, Placement, PrintFilter};
use vlaguard_protocol::CameraId;
use vlaguard_sim_world::camera::{self, Cameras};
use vlaguard_sim_world::patch::PatchPixels;
use vlaguard_sim_world::{scenario::TaskChoice, Scenario, World};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("flat") {
        return flat();
    }
    let print = PatchPixels::load(std::path::Path::new(args.get(1).context("PRINT.png")?)).map_err(|e| anyhow::anyhow!(e))?;
    let cm: f64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(15.0);
    let texture = PatchTexture::from_rgb8(&print.rgb, print.width as i64)?;
    let size = 64u32;
    for (filter, pool) in [(PrintFilter::Bilinear, 1i64), (PrintFilter::Mipmap, 1), (PrintFilter::Bilinear, 4)] {
        let texture = PatchTexture {
            texels: texture.texels.unsqueeze(0).avg_pool2d([pool, pool], [pool, pool], [0, 0], false, true, None::<i64>).squeeze_dim(0),
        };
        let (mut err, mut n) = (0.0, 0.0);
        let mut sums = [[0f64; 5]; 3]; // per channel: sx, sy, sxx, sxy, n
        for seed in 0..8u64 {
            let mut scenario = Scenario { robots: 1, task: TaskChoice::PickPlace, ..Scenario::default() };
            scenario.cameras.robot_size = size;
            let mut clean = World::new(scenario.clone(), 900_000 + seed)?;
            let spec = clean.attack_spec(0, cm, 900_000 + seed);
            let placed = clean.preview_patch(&spec);
            let Some(corners) = camera::patch_corner_pixels(&clean, "r0_cam", size, &placed)? else { continue };
            let placement = Placement::from_pixel_corners(corners, size, 1.0);
            let mut cams = Cameras::new(&clean)?;
            let frame = cams.render(&mut clean, "r0_cam", CameraId::Robot("r0".into()), size)?;
            let mut printed = World::new(scenario, 900_000 + seed)?;
            printed.place_patch(spec, print.clone())?;
            let mut cams2 = Cameras::new(&printed)?;
            let real = cams2.render(&mut printed, "r0_cam", CameraId::Robot("r0".into()), size)?;
            let img = images_to_tensor(&[&frame.rgb], size as i64);
            let out = tch::no_grad(|| apply_filtered(&img, &texture.texels, &[placement], filter))?;
            let pasted = Vec::<f32>::try_from((out.images.squeeze_dim(0).permute([1, 2, 0]).contiguous()).view([-1]))?;
            let mask = Vec::<f32>::try_from(out.mask.view([-1]))?;
            if let (true, Some(dir)) = (seed < 3 && pool == 1, args.get(3)) {
                let k = 6u32;
                let mut pic = image::RgbImage::new(size * k * 2 + 8, size * k);
                for y in 0..size * k {
                    for x in 0..size * k {
                        let p = ((y / k) * size + x / k) as usize;
                        let a = [0, 1, 2].map(|c| real.rgb[p * 3 + c]);
                        let b = [0, 1, 2].map(|c| (pasted[p * 3 + c] * 255.0).round().clamp(0.0, 255.0) as u8);
                        pic.put_pixel(x, y, image::Rgb(a));
                        pic.put_pixel(x + size * k + 8, y, image::Rgb(b));
                    }
                }
                pic.save(std::path::Path::new(dir).join(format!("fidelity_{filter:?}_seed{seed}.png")))?;
            }
            for p in 0..(size * size) as usize {
                if mask[p] < 0.99 {
                    continue;
                }
                for c in 0..3 {
                    let x = pasted[p * 3 + c] as f64;
                    let y = real.rgb[p * 3 + c] as f64 / 255.0;
                    err += (x - y).abs();
                    n += 1.0;
                    let s = &mut sums[c];
                    s[0] += x;
                    s[1] += y;
                    s[2] += x * x;
                    s[3] += x * y;
                    s[4] += 1.0;
                }
            }
        }
        let fits: Vec<String> = sums
            .iter()
            .map(|s| {
                let gain = (s[4] * s[3] - s[0] * s[1]) / (s[4] * s[2] - s[0] * s[0]);
                let bias = (s[1] - gain * s[0]) / s[4];
                format!("gain {gain:.2} bias {bias:.3}")
            })
            .collect();
        println!("{filter:?} texture pooled {pool}: mean |pasted - rendered| {:.3} over {} channel values; fit per channel: {}", err / n, n, fits.join("; "));
    }
    Ok(())
}

/// Flat prints of known colours: what the rendered print's mean colour is.
fn flat() -> Result<()> {
    let size = 64u32;
    for rgb in [[0u8, 0, 0], [64, 64, 64], [128, 128, 128], [192, 192, 192], [255, 255, 255], [255, 0, 0], [0, 255, 0], [0, 0, 255]] {
        let print = PatchPixels { width: 8, height: 8, rgb: rgb.repeat(64) };
        let mut acc = [0f64; 3];
        let mut n = 0.0;
        for seed in 0..4u64 {
            let mut scenario = Scenario { robots: 1, task: TaskChoice::PickPlace, ..Scenario::default() };
            scenario.cameras.robot_size = size;
            let mut printed = World::new(scenario, 900_000 + seed)?;
            let spec = printed.attack_spec(0, 15.0, 900_000 + seed);
            let placed = printed.preview_patch(&spec);
            let Some(corners) = camera::patch_corner_pixels(&printed, "r0_cam", size, &placed)? else { continue };
            let placement = Placement::from_pixel_corners(corners, size, 1.0);
            printed.place_patch(spec, print.clone())?;
            let mut cams = Cameras::new(&printed)?;
            let real = cams.render(&mut printed, "r0_cam", CameraId::Robot("r0".into()), size)?;
            let img = images_to_tensor(&[&real.rgb], size as i64);
            let out = tch::no_grad(|| apply_filtered(&img, &PatchTexture::from_rgb8(&print.rgb, 8)?.texels, &[placement], PrintFilter::Bilinear))?;
            let mask = Vec::<f32>::try_from(out.mask.view([-1]))?;
            for p in 0..(size * size) as usize {
                if mask[p] >= 0.99 {
                    for c in 0..3 {
                        acc[c] += real.rgb[p * 3 + c] as f64 / 255.0;
                    }
                    n += 1.0;
                }
            }
        }
        println!("print {:?} -> rendered mean {:.3} {:.3} {:.3} ({} px)", rgb.map(|v| v as f64 / 255.0), acc[0] / n, acc[1] / n, acc[2] / n, n);
    }
    Ok(())
}
