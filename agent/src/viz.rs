//! Pictures of where a policy looks: attention over the visual-token grid,
//! blended onto the (upscaled) camera frame.

/// A heat colour for t in [0, 1] (black-red-yellow-white).
fn heat(t: f32) -> [f32; 3] {
    let t = t.clamp(0.0, 1.0);
    [(3.0 * t).min(1.0), (3.0 * t - 1.0).clamp(0.0, 1.0), (3.0 * t - 2.0).clamp(0.0, 1.0)]
}

/// Blends `attention` (a `grid` x `grid` map, any scale) onto a `side` x
/// `side` RGB8 frame upscaled `scale` times; returns RGB8 of side * scale.
pub fn attention_overlay(rgb: &[u8], side: usize, attention: &[f32], grid: usize, scale: usize) -> Vec<u8> {
    let out_side = side * scale;
    // Colour only what stands out above a uniform spread.
    let max = attention.iter().cloned().fold(f32::MIN_POSITIVE, f32::max);
    let mean = attention.iter().sum::<f32>() / attention.len().max(1) as f32;
    let mut out = vec![0u8; out_side * out_side * 3];
    for y in 0..out_side {
        for x in 0..out_side {
            let (sx, sy) = (x / scale, y / scale);
            let cell = (sy * grid / side) * grid + sx * grid / side;
            let v = attention.get(cell).copied().unwrap_or(0.0);
            let a = ((v - mean) / (max - mean).max(1e-9)).clamp(0.0, 1.0);
            let h = heat(0.35 + 0.65 * a);
            let alpha = 0.7 * a;
            for c in 0..3 {
                let base = rgb.get((sy * side + sx) * 3 + c).copied().unwrap_or(0) as f32;
                out[(y * out_side + x) * 3 + c] = ((1.0 - alpha) * base + alpha * 255.0 * h[c]).round() as u8;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hot_cell_is_coloured_and_the_cold_one_is_not() {
        let rgb = vec![100u8; 8 * 8 * 3];
        let mut attn = vec![0.0; 4];
        attn[3] = 1.0; // bottom-right cell of a 2x2 grid
        let out = attention_overlay(&rgb, 8, &attn, 2, 2);
        let px = |x: usize, y: usize| &out[(y * 16 + x) * 3..(y * 16 + x) * 3 + 3];
        assert_eq!(px(0, 0), [100, 100, 100]);
        assert!(px(15, 15)[0] > 150);
    }
}
