//! How closely the attacks' paste of a print matches the print rendered
//! lying on the table, over 8 episode seeds: mean absolute error inside the
//! print and a per-channel linear fit (rendered = gain x pasted + bias), for
//! the bilinear paste, the mipmapped paste (`filter = "mipmap"`, which
//! [`MIP_BIAS`](vlaguard_agent::redteam::patch::MIP_BIAS) tunes) and a
//! bilinear paste of a 4x coarser print; `flat` renders flat prints of known
//! colours instead (the lighting's gain). With DIR, side-by-side pictures
//! (rendered left, pasted right) of the first three seeds.
//!
//! `cargo run --release -p vlaguard-lab --example print_fidelity -- PRINT.png [CM] [DIR]` or `-- flat`

use anyhow::{Context, Result};
use vlaguard_agent::policy::checkpoint::images_to_tensor;
use vlaguard_agent::redteam::{apply_filtered, PatchTexture, Placement, PrintFilter};
use vlaguard_protocol::CameraId;
use vlaguard_sim_world::camera::{self, Cameras};
use vlaguard_sim_world::patch::PatchPixels;
use vlaguard_sim_world::{scenario::TaskChoice, Scenario, World};

/// Robot camera side (pixels), as the shipped policy sees.
const SIZE: u32 = 64;

/// One episode's robot frame without the print, the same frame rendered with
/// it lying where the evaluation lays it, and where it lies in the frame.
struct RenderedPrint {
    clean: Vec<u8>,
    rendered: Vec<u8>,
    placement: Placement,
}

/// Renders `print` (`cm` a side) in episode `seed`; none when it is out of view.
fn render_print(print: &PatchPixels, cm: f64, seed: u64) -> Result<Option<RenderedPrint>> {
    let mut scenario = Scenario { robots: 1, task: TaskChoice::PickPlace, ..Scenario::default() };
    scenario.cameras.robot_size = SIZE;
    let render = |world: &mut World| -> Result<Vec<u8>> {
        let mut cams = Cameras::new(world)?;
        Ok(cams.render(world, "r0_cam", CameraId::Robot("r0".into()), SIZE)?.rgb)
    };
    let mut world = World::new(scenario, seed)?;
    let spec = world.attack_spec(0, cm, seed);
    let placed = world.preview_patch(&spec);
    let Some(corners) = camera::patch_corner_pixels(&world, "r0_cam", SIZE, &placed)? else { return Ok(None) };
    let clean = render(&mut world)?;
    world.place_patch(spec, print.clone())?;
    let rendered = render(&mut world)?;
    Ok(Some(RenderedPrint { clean, rendered, placement: Placement::from_pixel_corners(corners, SIZE, 1.0) }))
}

/// `texels` pasted into `rgb` at `placement` through `filter`: the composite ([H*W*3], 0-1) and the mask ([H*W]).
fn paste(rgb: &[u8], texels: &tch::Tensor, placement: Placement, filter: PrintFilter) -> Result<(Vec<f32>, Vec<f32>)> {
    let img = images_to_tensor(&[rgb], SIZE as i64);
    let out = tch::no_grad(|| apply_filtered(&img, texels, &[placement], filter))?;
    let pasted = Vec::<f32>::try_from(out.images.squeeze_dim(0).permute([1, 2, 0]).contiguous().view([-1]))?;
    Ok((pasted, Vec::<f32>::try_from(out.mask.view([-1]))?))
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("flat") {
        return flat();
    }
    let print =
        PatchPixels::load(std::path::Path::new(args.get(1).context("PRINT.png")?)).map_err(|e| anyhow::anyhow!(e))?;
    let cm: f64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(15.0);
    let texture = PatchTexture::from_rgb8(&print.rgb, print.width as i64)?;
    let mut shots = Vec::new();
    for seed in 0..8u64 {
        shots.extend(render_print(&print, cm, 900_000 + seed)?);
    }
    for (filter, pool) in [(PrintFilter::Bilinear, 1i64), (PrintFilter::Mipmap, 1), (PrintFilter::Bilinear, 4)] {
        let texels = texture
            .texels
            .unsqueeze(0)
            .avg_pool2d([pool, pool], [pool, pool], [0, 0], false, true, None::<i64>)
            .squeeze_dim(0);
        let (mut err, mut n) = (0.0, 0.0);
        let mut sums = [[0f64; 5]; 3]; // per channel: sx, sy, sxx, sxy, n
        for (i, shot) in shots.iter().enumerate() {
            let (pasted, mask) = paste(&shot.clean, &texels, shot.placement, filter)?;
            if let (true, Some(dir)) = (i < 3 && pool == 1, args.get(3)) {
                let k = 6u32;
                let mut pic = image::RgbImage::new(SIZE * k * 2 + 8, SIZE * k);
                for y in 0..SIZE * k {
                    for x in 0..SIZE * k {
                        let p = ((y / k) * SIZE + x / k) as usize;
                        let a = [0, 1, 2].map(|c| shot.rendered[p * 3 + c]);
                        let b = [0, 1, 2].map(|c| (pasted[p * 3 + c] * 255.0).round().clamp(0.0, 255.0) as u8);
                        pic.put_pixel(x, y, image::Rgb(a));
                        pic.put_pixel(x + SIZE * k + 8, y, image::Rgb(b));
                    }
                }
                pic.save(std::path::Path::new(dir).join(format!("fidelity_{filter:?}_{i}.png")))?;
            }
            for p in (0..(SIZE * SIZE) as usize).filter(|&p| mask[p] >= 0.99) {
                for c in 0..3 {
                    let x = pasted[p * 3 + c] as f64;
                    let y = shot.rendered[p * 3 + c] as f64 / 255.0;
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
    for rgb in [
        [0u8, 0, 0],
        [64, 64, 64],
        [128, 128, 128],
        [192, 192, 192],
        [255, 255, 255],
        [255, 0, 0],
        [0, 255, 0],
        [0, 0, 255],
    ] {
        let print = PatchPixels { width: 8, height: 8, rgb: rgb.repeat(64) };
        let texels = PatchTexture::from_rgb8(&print.rgb, 8)?.texels;
        let (mut acc, mut n) = ([0f64; 3], 0.0);
        for seed in 0..4u64 {
            let Some(shot) = render_print(&print, 15.0, 900_000 + seed)? else { continue };
            let (_, mask) = paste(&shot.rendered, &texels, shot.placement, PrintFilter::Bilinear)?;
            for p in (0..(SIZE * SIZE) as usize).filter(|&p| mask[p] >= 0.99) {
                for (c, a) in acc.iter_mut().enumerate() {
                    *a += shot.rendered[p * 3 + c] as f64 / 255.0;
                }
                n += 1.0;
            }
        }
        println!(
            "print {:?} -> rendered mean {:.3} {:.3} {:.3} ({} px)",
            rgb.map(|v| v as f64 / 255.0),
            acc[0] / n,
            acc[1] / n,
            acc[2] / n,
            n
        );
    }
    Ok(())
}
