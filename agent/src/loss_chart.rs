//! The training curve as a picture (`OUT/loss.png`): each step's loss, its running mean, and
//! the validation loss of each checkpoint, on a logarithmic loss axis with labelled ticks, so a
//! run's progress and whether validation still falls can be seen at a glance.

use std::path::Path;

use anyhow::{Context, Result};

use crate::files::write_atomic;
use crate::pictures::{draw_text, png_bytes, text_width, with_legend};

/// Steps the running mean covers.
const MEAN_OF: usize = 10;

const WIDTH: usize = 720;
const HEIGHT: usize = 360;
/// Room left of the plot for the loss labels, below it for the steps.
const LEFT: usize = 48;
const BOTTOM: usize = 24;
const TOP: usize = 10;
const RIGHT: usize = 16;

const STEP: [u8; 3] = [240, 175, 175];
const MEAN: [u8; 3] = [190, 30, 30];
const VALID: [u8; 3] = [30, 80, 200];
const GRID: [u8; 3] = [228, 228, 228];
const INK: [u8; 3] = [0, 0, 0];

/// `(step, loss)` from the first two columns of a training CSV (`loss.csv`: step, loss,
/// learning rate; `valid.csv`: step, loss) after its header. A missing file is no points (a run
/// before its first validation); a last line without its newline (cut short by a crash), a line
/// without the header's columns and one with a value that does not parse are skipped
/// ([`render`] leaves out what a log axis cannot show).
fn read_points(path: &Path) -> Result<Vec<(f64, f64)>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    // Every line the trainer writes ends with a newline.
    let whole = text.rfind('\n').map_or("", |end| &text[..end]);
    let mut lines = whole.lines();
    let columns = lines.next().map_or(0, |h| h.split(',').count());
    Ok(lines
        .filter(|l| l.split(',').count() == columns)
        .filter_map(|l| {
            let mut f = l.split(',');
            let step = f.next()?.trim().parse().ok()?;
            Some((step, f.next()?.trim().parse().ok()?))
        })
        .collect())
}

/// A point a log axis can show: finite, loss above zero, step not below zero.
fn plotted(&(step, loss): &(f64, f64)) -> bool {
    step.is_finite() && step >= 0.0 && loss.is_finite() && loss > 0.0
}

/// `dir/loss.png` from `dir/loss.csv` and `dir/valid.csv` (a training folder or a bundle; the
/// validation loss may be missing, the training loss not).
pub fn write(dir: &Path) -> Result<()> {
    let csv = dir.join("loss.csv");
    if !csv.is_file() {
        anyhow::bail!(
            "{}: no such file (a folder `scene-llm train` wrote has one)",
            csv.display()
        );
    }
    let train = read_points(&csv)?;
    let valid = read_points(&dir.join("valid.csv"))?;
    let (w, h, rgb) = render(&train, &valid);
    // Replaced whole: a stop mid-write leaves the last picture, not half of one.
    write_atomic(&dir.join("loss.png"), &png_bytes(w, h, &rgb)?)
}

/// Where the plot maps steps and losses: x from step 0 to the last, y from the largest loss
/// (top) to the smallest (bottom), logarithmic.
#[derive(Clone, Copy, Debug)]
struct Axes {
    last_step: f64,
    low: f64,
    high: f64,
}

impl Axes {
    fn of(points: impl Iterator<Item = (f64, f64)>) -> Axes {
        let mut a = Axes {
            last_step: 1.0,
            low: f64::INFINITY,
            high: 0.0,
        };
        for (s, l) in points {
            a.last_step = a.last_step.max(s);
            a.low = a.low.min(l);
            a.high = a.high.max(l);
        }
        if !a.low.is_finite() {
            (a.low, a.high) = (0.1, 10.0);
        }
        if a.high <= a.low * 1.01 {
            (a.low, a.high) = (a.low / 1.1, a.high * 1.1);
        }
        a
    }

    /// The pixel column of `step`.
    fn x(&self, step: f64) -> usize {
        let span = (WIDTH - LEFT - RIGHT - 1) as f64;
        LEFT + ((step / self.last_step).clamp(0.0, 1.0) * span).round() as usize
    }

    /// The pixel row of `loss`.
    fn y(&self, loss: f64) -> usize {
        let span = (HEIGHT - TOP - BOTTOM - 1) as f64;
        let t = (self.high.ln() - loss.ln()) / (self.high.ln() - self.low.ln());
        TOP + (t.clamp(0.0, 1.0) * span).round() as usize
    }
}

/// The chart with its legend: (width, height, RGB8). Points a log axis cannot show are left
/// out.
fn render(train: &[(f64, f64)], valid: &[(f64, f64)]) -> (usize, usize, Vec<u8>) {
    let train: Vec<(f64, f64)> = train.iter().copied().filter(plotted).collect();
    let valid: Vec<(f64, f64)> = valid.iter().copied().filter(plotted).collect();
    let (train, valid) = (&train[..], &valid[..]);
    let axes = Axes::of(train.iter().chain(valid).copied());
    let mut rgb = vec![255u8; WIDTH * HEIGHT * 3];
    let mut put = |x: usize, y: usize, c: [u8; 3]| {
        if x < WIDTH && y < HEIGHT {
            rgb[(y * WIDTH + x) * 3..(y * WIDTH + x) * 3 + 3].copy_from_slice(&c);
        }
    };
    let (bottom, right) = (HEIGHT - BOTTOM - 1, WIDTH - RIGHT - 1);
    let loss_ticks = log_ticks(axes.low, axes.high);
    let step_ticks = linear_ticks(axes.last_step);
    for &(v, _) in &loss_ticks {
        let y = axes.y(v);
        (LEFT..=right).for_each(|x| put(x, y, GRID));
    }
    for &s in &step_ticks {
        let x = axes.x(s);
        (TOP..=bottom).for_each(|y| put(x, y, GRID));
    }
    for &(s, l) in train {
        put(axes.x(s), axes.y(l), STEP);
    }
    let mean = running_mean(train, MEAN_OF);
    if let [(s, l)] = mean[..] {
        // Too few steps for a line: the one mean as a dot.
        for d in 0..9 {
            put(
                (axes.x(s) + d % 3).saturating_sub(1),
                (axes.y(l) + d / 3).saturating_sub(1),
                MEAN,
            );
        }
    }
    for (points, color) in [(&mean[..], MEAN), (valid, VALID)] {
        for pair in points.windows(2) {
            let [(s0, l0), (s1, l1)] = [pair[0], pair[1]];
            line(
                (axes.x(s0), axes.y(l0)),
                (axes.x(s1), axes.y(l1)),
                |x, y| put(x, y, color),
            );
        }
    }
    for &(s, l) in valid {
        let (x, y) = (axes.x(s), axes.y(l));
        for d in 0..25 {
            put(
                (x + d % 5).saturating_sub(2),
                (y + d / 5).saturating_sub(2),
                VALID,
            );
        }
    }
    (LEFT..=right).for_each(|x| put(x, bottom, INK));
    (TOP..=bottom).for_each(|y| put(LEFT, y, INK));
    for (v, label) in &loss_ticks {
        let left = LEFT.saturating_sub(4 + text_width(label, 1));
        draw_text(
            &mut rgb,
            WIDTH,
            (left, axes.y(*v).saturating_sub(3)),
            label,
            1,
            INK,
        );
    }
    for &s in &step_ticks {
        let label = format!("{s}");
        let left = axes.x(s).saturating_sub(text_width(&label, 1) / 2);
        draw_text(&mut rgb, WIDTH, (left, bottom + 6), &label, 1, INK);
    }
    let mean_label = format!("mean of {MEAN_OF} steps");
    with_legend(
        WIDTH,
        HEIGHT,
        rgb,
        &[
            ("loss at each step", STEP),
            (&mean_label, MEAN),
            ("validation loss", VALID),
        ],
    )
}

/// The mean of each step's loss and the `n - 1` before it, from the `n`-th step on (all of
/// them when there are fewer).
fn running_mean(points: &[(f64, f64)], n: usize) -> Vec<(f64, f64)> {
    let n = n.clamp(1, points.len().max(1));
    points
        .windows(n)
        .map(|w| {
            let last = w[w.len() - 1].0;
            (last, w.iter().map(|p| p.1).sum::<f64>() / w.len() as f64)
        })
        .collect()
}

/// Losses to mark between `low` and `high`, with their labels ("0.5", "2"): 1, 2 and 5 times the
/// powers of ten, else every digit's, else every tenth's (at most eight of them), the first of
/// these that puts two or more inside.
fn log_ticks(low: f64, high: f64) -> Vec<(f64, String)> {
    let (first, last) = (low.log10().floor() as i32, high.log10().ceil() as i32);
    // n · 10^p, computed so that 0.3 is the 0.3 a CSV parses (3 / 10, not 3 · 0.1).
    let within = |ns: &[u32], shift: i32| -> Vec<(f64, String)> {
        (first..=last)
            .flat_map(|e| ns.iter().map(move |&n| (n, e + shift)))
            .filter_map(|(n, p)| {
                let v = if p < 0 {
                    f64::from(n) / 10f64.powi(-p)
                } else {
                    f64::from(n) * 10f64.powi(p)
                };
                let decimals = usize::try_from(-p).unwrap_or(0);
                (v >= low && v <= high).then(|| (v, format!("{v:.decimals$}")))
            })
            .collect()
    };
    let coarse = within(&[1, 2, 5], 0);
    if coarse.len() >= 2 {
        return coarse;
    }
    let digits = within(&[1, 2, 3, 4, 5, 6, 7, 8, 9], 0);
    if digits.len() >= 2 {
        return digits;
    }
    let tenths: Vec<u32> = (10..100).collect();
    let fine = within(&tenths, -1);
    let every = fine.len().div_ceil(8).max(1);
    fine.into_iter().step_by(every).collect()
}

/// Steps to mark from 0 to `last`: multiples of 1, 2 or 5 times a power of ten, at most eight
/// intervals.
fn linear_ticks(last: f64) -> Vec<f64> {
    let raw = (last / 8.0).max(1.0);
    let power = 10f64.powi(raw.log10().floor() as i32);
    let every = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * power)
        .find(|&e| e >= raw)
        .unwrap_or(10.0 * power);
    (0..)
        .map(|i| i as f64 * every)
        .take_while(|&s| s <= last)
        .collect()
}

/// The pixels from `a` to `b` (Bresenham).
fn line(a: (usize, usize), b: (usize, usize), mut put: impl FnMut(usize, usize)) {
    let (mut x, mut y) = (a.0 as i64, a.1 as i64);
    let (x1, y1) = (b.0 as i64, b.1 as i64);
    let (dx, dy) = ((x1 - x).abs(), -(y1 - y).abs());
    let (sx, sy) = (if x < x1 { 1 } else { -1 }, if y < y1 { 1 } else { -1 });
    let mut err = dx + dy;
    loop {
        put(x as usize, y as usize);
        if x == x1 && y == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pixel(rgb: &[u8], w: usize, x: usize, y: usize) -> [u8; 3] {
        let i = (y * w + x) * 3;
        [rgb[i], rgb[i + 1], rgb[i + 2]]
    }

    /// A curve 4·e^(−s/30) + 0.3 over 100 steps and a validation loss 0.05 above it every 10:
    /// the axes span the step-1 loss (4.169) down to the step-100 loss (0.4427), and each
    /// validation point's marker sits where a log axis over that span puts it.
    #[test]
    fn validation_points_sit_on_a_log_axis_over_the_losses_span() {
        let f = |s: f64| 4.0 * (-s / 30.0).exp() + 0.3;
        let train: Vec<(f64, f64)> = (1..=100).map(|s| (s as f64, f(s as f64))).collect();
        let valid: Vec<(f64, f64)> = (1..=10)
            .map(|i| (i as f64 * 10.0, f(i as f64 * 10.0) + 0.05))
            .collect();
        let (w, h, rgb) = render(&train, &valid);
        assert_eq!(w, WIDTH);
        assert!(h > HEIGHT, "a legend below the plot");
        let axes = Axes::of(train.iter().chain(&valid).copied());
        assert!((axes.high - 4.1689).abs() < 1e-3, "{}", axes.high);
        assert!((axes.low - 0.44268).abs() < 1e-4, "{}", axes.low);
        for &(s, l) in &valid {
            // Independently: the fraction of the log span below the top.
            let t = (4.16886f64.ln() - l.ln()) / (4.16886f64.ln() - 0.442679f64.ln());
            let y = TOP + (t * (HEIGHT - TOP - BOTTOM - 1) as f64).round() as usize;
            let x = LEFT + (s / 100.0 * (WIDTH - LEFT - RIGHT - 1) as f64).round() as usize;
            assert_eq!(pixel(&rgb, w, x, y), VALID, "validation at step {s}");
        }
        // A loss of 1 lies at that fraction of the height; the tick there is labelled "1",
        // so ink sits left of the axis on its row.
        let y1 = axes.y(1.0);
        assert!(
            (0..LEFT).any(|x| pixel(&rgb, w, x, y1) == INK),
            "label of 1"
        );
    }

    #[test]
    fn ticks_are_round_numbers_inside_the_span() {
        let t: Vec<String> = log_ticks(0.25, 4.2).into_iter().map(|t| t.1).collect();
        assert_eq!(t, ["0.5", "1", "2"]);
        // Too narrow for 1-2-5: every digit's; a top of exactly 0.3 keeps its tick.
        let t: Vec<String> = log_ticks(0.25, 0.45).into_iter().map(|t| t.1).collect();
        assert_eq!(t, ["0.3", "0.4"]);
        let t: Vec<String> = log_ticks(0.15, 0.3).into_iter().map(|t| t.1).collect();
        assert_eq!(t, ["0.2", "0.3"]);
        // Too narrow for digits: tenths of them, 0.41 to 0.49, nine, so every second.
        let t: Vec<String> = log_ticks(0.41, 0.49).into_iter().map(|t| t.1).collect();
        assert_eq!(t, ["0.41", "0.43", "0.45", "0.47", "0.49"]);
        assert_eq!(
            linear_ticks(300.0),
            [0.0, 50.0, 100.0, 150.0, 200.0, 250.0, 300.0]
        );
        assert_eq!(linear_ticks(7.0), [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]);
    }

    /// One point, equal losses, and points no log axis shows still give a labelled scale.
    #[test]
    fn a_run_of_one_step_or_of_equal_losses_still_has_a_scale() {
        for train in [
            vec![(1.0, 2.5)],
            vec![(1.0, 0.45), (2.0, 0.45), (3.0, 0.45)],
        ] {
            let axes = Axes::of(train.iter().copied());
            assert!(log_ticks(axes.low, axes.high).len() >= 2, "{train:?}");
            let bad = [(4.0, 0.0), (5.0, f64::NAN), (-1.0, 1.0)];
            let with_bad: Vec<(f64, f64)> = train.iter().chain(&bad).copied().collect();
            assert_eq!(render(&train, &[]).2, render(&with_bad, &bad).2);
        }
    }

    #[test]
    fn the_running_mean_covers_the_last_n_steps() {
        let p: Vec<(f64, f64)> = (1..=5).map(|s| (s as f64, s as f64)).collect();
        assert_eq!(running_mean(&p, 3), [(3.0, 2.0), (4.0, 3.0), (5.0, 4.0)]);
        assert_eq!(running_mean(&p[..2], 3), [(2.0, 1.5)]);
        assert!(running_mean(&[], 3).is_empty());
    }

    #[test]
    fn a_line_cut_short_and_a_missing_file_are_not_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("loss.csv");
        std::fs::write(&path, "step,loss,lr\n1,2.5,0.001\n2,2.0,0.001\n3,1.").unwrap();
        assert_eq!(read_points(&path).unwrap(), [(1.0, 2.5), (2.0, 2.0)]);
        // Both columns there, but the line has no end yet: its loss may be cut short.
        let valid = dir.path().join("valid.csv");
        std::fs::write(&valid, "step,loss\n10,0.5\n20,0.39").unwrap();
        assert_eq!(read_points(&valid).unwrap(), [(10.0, 0.5)]);
        std::fs::remove_file(&valid).unwrap();
        std::fs::write(&path, "step,loss,lr\n1,2.5,0.001\n2,x,0.001\n").unwrap();
        assert_eq!(read_points(&path).unwrap(), [(1.0, 2.5)]);
        assert!(read_points(&dir.path().join("valid.csv"))
            .unwrap()
            .is_empty());
        write(dir.path()).unwrap();
        assert!(dir.path().join("loss.png").exists());
        let empty = tempfile::tempdir().unwrap();
        let e = write(empty.path()).unwrap_err().to_string();
        assert!(e.contains("loss.csv: no such file"), "{e}");
    }
}
