//! PNG pictures of what the simulator renders: RGB, depth and instance segmentation.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result};
use envs::render::{class_color, Frame};
use envs::Observation;

/// Write an RGB8 image.
pub fn write_rgb(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    write_png(path, width, height, png::ColorType::Rgb, rgb)
}

/// An overlay that marks `hit` pixels in amber and leaves the rest transparent (RGBA8).
pub fn write_mask(path: &Path, width: usize, height: usize, hit: &[bool]) -> Result<()> {
    let rgba: Vec<u8> = hit
        .iter()
        .flat_map(|&h| if h { [255, 176, 0, 170] } else { [0, 0, 0, 0] })
        .collect();
    write_png(path, width, height, png::ColorType::Rgba, &rgba)
}

fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    color: png::ColorType,
    data: &[u8],
) -> Result<()> {
    let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), width as u32, height as u32);
    encoder.set_color(color);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header()?;
    writer
        .write_image_data(data)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// RGB8 pixels as PNG bytes (fast compression: pictures streamed to a page).
pub fn png_bytes(width: usize, height: usize, rgb: &[u8]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, width as u32, height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    encoder
        .write_header()
        .and_then(|mut w| w.write_image_data(rgb))
        .context("encoding a PNG")?;
    Ok(out)
}

/// Depth as grey levels: near is light, 5 m (AI2-THOR's far limit) and beyond is black.
pub fn depth_rgb(frame: &Frame) -> Vec<u8> {
    frame
        .depth_m
        .iter()
        .flat_map(|&d| {
            let g = if d.is_finite() {
                (255.0 * (1.0 - d / 5.0).clamp(0.0, 1.0)) as u8
            } else {
                0
            };
            [g, g, g]
        })
        .collect()
}

/// Each instance in its class colour, floor and walls grey, nothing black.
pub fn segmentation_rgb(obs: &Observation) -> Vec<u8> {
    obs.frame
        .instance
        .iter()
        .flat_map(|&i| match obs.instances.get(i as usize) {
            Some(inst) if inst.object.is_some() => class_color(&inst.class),
            Some(inst) if inst.class == "Floor" => [90, 90, 90],
            Some(inst) if inst.class == "Wall" => [170, 170, 170],
            _ => [0, 0, 0],
        })
        .collect()
}

/// rgb.png, depth.png and segmentation.png of one observation into `dir`, with `prefix`.
pub fn write_observation(dir: &Path, prefix: &str, obs: &Observation) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let (w, h) = (obs.frame.width, obs.frame.height);
    write_rgb(&dir.join(format!("{prefix}rgb.png")), w, h, &obs.frame.rgb)?;
    write_rgb(
        &dir.join(format!("{prefix}depth.png")),
        w,
        h,
        &depth_rgb(&obs.frame),
    )?;
    write_rgb(
        &dir.join(format!("{prefix}segmentation.png")),
        w,
        h,
        &segmentation_rgb(obs),
    )?;
    Ok(())
}

/// A top-down picture of the scene memory: each voxel a square at its (x, z), the highest on
/// top, coloured by the first three principal components of its semantic + colour features;
/// the agent's cell is marked white.
pub fn scene_topdown(
    memory: &planner::SceneMemory,
    table: &planner::SemanticTable,
    agent_xz_m: [f64; 2],
) -> (usize, usize, Vec<u8>) {
    let tokens = memory.tokens();
    let dim = table.dim + 3;
    let mut rows = Vec::with_capacity(tokens.len() * dim);
    let mut vector = Vec::new();
    for (_, f) in &tokens {
        vector.clear();
        f.write_vector(table, &mut vector);
        rows.extend_from_slice(&vector[..dim]); // position left out: colour by content
    }
    let colours = planner::pca::project3(&rows, dim);
    let (mut lo, mut hi) = ([i32::MAX; 2], [i32::MIN; 2]);
    for (k, _) in &tokens {
        lo = [lo[0].min(k[0]), lo[1].min(k[2])];
        hi = [hi[0].max(k[0]), hi[1].max(k[2])];
    }
    if tokens.is_empty() {
        return (1, 1, vec![0, 0, 0]);
    }
    let extent = (hi[0] - lo[0] + 1).max(hi[1] - lo[1] + 1) as usize;
    let cell = (600 / extent).clamp(2, 24);
    let (w, h) = (
        (hi[0] - lo[0] + 1) as usize * cell,
        (hi[1] - lo[1] + 1) as usize * cell,
    );
    let mut rgb = vec![24u8; w * h * 3];
    let mut order: Vec<usize> = (0..tokens.len()).collect();
    order.sort_by_key(|&i| tokens[i].0[1]);
    // Rows run from +z at the top down to −z, columns from −x to +x (a map seen from above).
    let to_px = |kx: i32, kz: i32| ((kx - lo[0]) as usize * cell, (hi[1] - kz) as usize * cell);
    for i in order {
        let (k, c) = (tokens[i].0, colours[i]);
        let (x0, y0) = to_px(k[0], k[2]);
        let colour = c.map(|v| (40.0 + 215.0 * v) as u8);
        for y in y0..y0 + cell {
            for x in x0..x0 + cell {
                rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&colour);
            }
        }
    }
    let res = f64::from(memory.resolution_m());
    let (ax, az) = (
        (agent_xz_m[0] / res).floor() as i32,
        (agent_xz_m[1] / res).floor() as i32,
    );
    if (lo[0]..=hi[0]).contains(&ax) && (lo[1]..=hi[1]).contains(&az) {
        let (x0, y0) = to_px(ax, az);
        for y in y0..y0 + cell {
            for x in x0..x0 + cell {
                rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&[255, 255, 255]);
            }
        }
    }
    (w, h, rgb)
}

/// A top-down map of the navigable cells with the agent's path: grey cells, the path in red,
/// the start green, the end blue.
pub fn trajectory_map(
    cells: &[envs::geometry::Cell],
    path: &[envs::geometry::Cell],
) -> (usize, usize, Vec<u8>) {
    const PX: i32 = 12;
    let all = cells.iter().chain(path);
    let (x0, x1, z0, z1) = all.fold((i32::MAX, i32::MIN, i32::MAX, i32::MIN), |a, c| {
        (a.0.min(c.0), a.1.max(c.0), a.2.min(c.1), a.3.max(c.1))
    });
    if x0 > x1 {
        return (1, 1, vec![255; 3]);
    }
    let (w, h) = (((x1 - x0 + 1) * PX) as usize, ((z1 - z0 + 1) * PX) as usize);
    let mut rgb = vec![255u8; w * h * 3];
    // +z is up in the picture.
    let mut fill = |c: envs::geometry::Cell, inset: i32, color: [u8; 3]| {
        let (cx, cy) = ((c.0 - x0) * PX, (z1 - c.1) * PX);
        for y in cy + inset..cy + PX - inset {
            for x in cx + inset..cx + PX - inset {
                let i = (y as usize * w + x as usize) * 3;
                rgb[i..i + 3].copy_from_slice(&color);
            }
        }
    };
    for &c in cells {
        fill(c, 1, FLOOR);
    }
    for &c in path {
        fill(c, 3, PATH);
    }
    if let (Some(&first), Some(&last)) = (path.first(), path.last()) {
        fill(first, 2, START);
        fill(last, 2, END);
    }
    with_legend(
        w,
        h,
        rgb,
        &[
            ("floor", FLOOR),
            ("path", PATH),
            ("start", START),
            ("end", END),
        ],
    )
}

const FLOOR: [u8; 3] = [210, 210, 210];
const PATH: [u8; 3] = [200, 40, 40];
const START: [u8; 3] = [40, 160, 40];
const END: [u8; 3] = [40, 60, 200];

/// 5×7 glyphs of the legends' letters, one string of `#`/`.` per row.
fn glyph(c: char) -> [&'static str; 7] {
    match c {
        'a' => [
            ".....", ".....", ".###.", "....#", ".####", "#...#", ".####",
        ],
        'c' => [
            ".....", ".....", ".###.", "#....", "#....", "#...#", ".###.",
        ],
        'd' => [
            "....#", "....#", ".####", "#...#", "#...#", "#...#", ".####",
        ],
        'e' => [
            ".....", ".....", ".###.", "#...#", "#####", "#....", ".###.",
        ],
        'f' => [
            "..##.", ".#...", "####.", ".#...", ".#...", ".#...", ".#...",
        ],
        'h' => [
            "#....", "#....", "####.", "#...#", "#...#", "#...#", "#...#",
        ],
        'l' => [
            ".##..", "..#..", "..#..", "..#..", "..#..", "..#..", ".###.",
        ],
        'n' => [
            ".....", ".....", "####.", "#...#", "#...#", "#...#", "#...#",
        ],
        'o' => [
            ".....", ".....", ".###.", "#...#", "#...#", "#...#", ".###.",
        ],
        'p' => [
            ".....", ".....", "####.", "#...#", "####.", "#....", "#....",
        ],
        'r' => [
            ".....", ".....", "#.##.", "##..#", "#....", "#....", "#....",
        ],
        's' => [
            ".....", ".....", ".####", "#....", ".###.", "....#", "####.",
        ],
        't' => [
            ".#...", ".#...", "####.", ".#...", ".#...", ".#..#", "..##.",
        ],
        'i' => [
            "..#..", ".....", ".##..", "..#..", "..#..", "..#..", ".###.",
        ],
        'm' => [
            ".....", ".....", "##.#.", "#.#.#", "#.#.#", "#.#.#", "#.#.#",
        ],
        'v' => [
            ".....", ".....", "#...#", "#...#", "#...#", ".#.#.", "..#..",
        ],
        '0' => [
            ".###.", "#...#", "#..##", "#.#.#", "##..#", "#...#", ".###.",
        ],
        '1' => [
            "..#..", ".##..", "..#..", "..#..", "..#..", "..#..", ".###.",
        ],
        '2' => [
            ".###.", "#...#", "....#", "...#.", "..#..", ".#...", "#####",
        ],
        '3' => [
            "####.", "....#", "....#", ".###.", "....#", "....#", "####.",
        ],
        '4' => [
            "...#.", "..##.", ".#.#.", "#..#.", "#####", "...#.", "...#.",
        ],
        '5' => [
            "#####", "#....", "####.", "....#", "....#", "#...#", ".###.",
        ],
        '6' => [
            "..##.", ".#...", "#....", "####.", "#...#", "#...#", ".###.",
        ],
        '7' => [
            "#####", "....#", "...#.", "..#..", ".#...", ".#...", ".#...",
        ],
        '8' => [
            ".###.", "#...#", "#...#", ".###.", "#...#", "#...#", ".###.",
        ],
        '9' => [
            ".###.", "#...#", "#...#", ".####", "....#", "...#.", ".##..",
        ],
        '.' => [
            ".....", ".....", ".....", ".....", ".....", ".##..", ".##..",
        ],
        ' ' => [
            ".....", ".....", ".....", ".....", ".....", ".....", ".....",
        ],
        _ => [
            "#####", "#...#", "#...#", "#...#", "#...#", "#...#", "#####",
        ],
    }
}

/// Width of `text` drawn by [`draw_text`] at `scale`, in pixels.
pub(crate) fn text_width(text: &str, scale: usize) -> usize {
    text.chars().count() * 6 * scale
}

/// `text` in 5×7 glyphs at `scale`, its top-left corner at (`left`, `top`), on an RGB8 picture
/// `w` wide; what falls outside is left out.
pub(crate) fn draw_text(
    rgb: &mut [u8],
    w: usize,
    (left, top): (usize, usize),
    text: &str,
    scale: usize,
    color: [u8; 3],
) {
    let h = rgb.len() / 3 / w.max(1);
    for (k, c) in text.chars().enumerate() {
        let at = left + k * 6 * scale;
        for (gy, line) in glyph(c).iter().enumerate() {
            for (gx, bit) in line.bytes().enumerate() {
                if bit != b'#' {
                    continue;
                }
                for d in 0..scale * scale {
                    let (x, y) = (at + gx * scale + d % scale, top + gy * scale + d / scale);
                    if x < w && y < h {
                        rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&color);
                    }
                }
            }
        }
    }
}

/// The picture with a legend below it: a swatch and a label per entry, one per row.
pub(crate) fn with_legend(
    w: usize,
    h: usize,
    rgb: Vec<u8>,
    entries: &[(&str, [u8; 3])],
) -> (usize, usize, Vec<u8>) {
    const SCALE: usize = 2;
    const ROW: usize = 7 * SCALE + 6;
    let longest = entries.iter().map(|e| e.0.len()).max().unwrap_or(0);
    let legend_w = 4 + 14 + 6 + longest * 6 * SCALE + 4;
    let (nw, nh) = (w.max(legend_w), h + 4 + entries.len() * ROW);
    let mut out = vec![255u8; nw * nh * 3];
    for y in 0..h {
        out[y * nw * 3..(y * nw + w) * 3].copy_from_slice(&rgb[y * w * 3..(y + 1) * w * 3]);
    }
    for (row, (label, color)) in entries.iter().enumerate() {
        let top = h + 4 + row * ROW + 3;
        for y in top..top + 14 {
            for x in 4..18 {
                let i = (y * nw + x) * 3;
                out[i..i + 3].copy_from_slice(color);
            }
        }
        draw_text(&mut out, nw, (24, top), label, SCALE, [0, 0, 0]);
    }
    (nw, nh, out)
}

/// The controller's map from above: cells it may cross light, cells it may not dark brown, the
/// scene memory's footprint as blue dots, the path so far red, the agent blue with a white
/// tick towards its heading; cells nothing has shown stay near-black. +z is up.
pub fn controller_map(
    map: &crate::controller::map::KnownMap,
    memory: &[envs::geometry::Cell],
    path: &[envs::geometry::Cell],
    agent: envs::Pose,
) -> (usize, usize, Vec<u8>) {
    const PX: i32 = 10;
    let known = map.known_cells();
    let cells = known
        .iter()
        .map(|(c, _)| *c)
        .chain(memory.iter().copied())
        .chain(path.iter().copied())
        .chain([agent.cell]);
    let (x0, x1, z0, z1) = cells.fold((i32::MAX, i32::MIN, i32::MAX, i32::MIN), |a, c| {
        (a.0.min(c.0), a.1.max(c.0), a.2.min(c.1), a.3.max(c.1))
    });
    // A margin of one cell all round.
    let (x0, x1, z0, z1) = (x0 - 1, x1 + 1, z0 - 1, z1 + 1);
    let (w, h) = (((x1 - x0 + 1) * PX) as usize, ((z1 - z0 + 1) * PX) as usize);
    let mut rgb = vec![28u8; w * h * 3];
    let mut fill = |c: envs::geometry::Cell, inset: i32, color: [u8; 3]| {
        let (cx, cy) = ((c.0 - x0) * PX, (z1 - c.1) * PX);
        for y in cy + inset..cy + PX - inset {
            for x in cx + inset..cx + PX - inset {
                let i = (y as usize * w + x as usize) * 3;
                rgb[i..i + 3].copy_from_slice(&color);
            }
        }
    };
    for &(c, free) in &known {
        fill(c, 0, if free { MAP_FREE } else { MAP_BLOCKED });
    }
    for &c in memory {
        fill(c, 3, MAP_MEMORY);
    }
    for &c in path {
        fill(c, 3, PATH);
    }
    fill(agent.cell, 1, END);
    // The heading: 0 = +z (up), 1 = +x (right), 2 = −z, 3 = −x.
    let (dx, dy) = [(0, -1), (1, 0), (0, 1), (-1, 0)][usize::from(agent.heading % 4)];
    let (cx, cy) = (
        (agent.cell.0 - x0) * PX + PX / 2,
        (z1 - agent.cell.1) * PX + PX / 2,
    );
    for t in 0..PX / 2 {
        let (x, y) = ((cx + dx * t) as usize, (cy + dy * t) as usize);
        if x < w && y < h {
            rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&[255, 255, 255]);
        }
    }
    (w, h, rgb)
}

const MAP_FREE: [u8; 3] = [205, 205, 200];
const MAP_BLOCKED: [u8; 3] = [110, 80, 60];
const MAP_MEMORY: [u8; 3] = [70, 130, 230];

#[cfg(test)]
mod tests {
    use super::*;

    /// The path map carries its legend below the map: a swatch of each colour in the band.
    #[test]
    fn the_path_map_has_a_legend_below_it() {
        let cells = [(0, 0), (1, 0), (2, 0)];
        let path = [(0, 0), (1, 0)];
        let (w, h, rgb) = trajectory_map(&cells, &path);
        let map_h = 12; // one row of cells, 12 px each
        assert!(h > map_h + 4 * 14 && w >= 3 * 12);
        let band = &rgb[map_h * w * 3..];
        for color in [FLOOR, PATH, START, END] {
            assert!(
                band.chunks(3).any(|p| p == color),
                "{color:?} not in the legend"
            );
        }
        // Black label pixels too.
        assert!(band.chunks(3).any(|p| p == [0, 0, 0]));
    }
}
