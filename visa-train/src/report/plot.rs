//! Line plots with shaded bands, drawn straight into a PNG: learning curves (`curves`,
//! `train`) and the experiments' figures. A 5×7 bitmap font labels axes and legends, so no
//! font file or system library is needed.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use image::{Rgb, RgbImage};

/// One curve: a mean with an optional band.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// x values, increasing.
    pub x: Vec<f64>,
    /// y values.
    pub y: Vec<f64>,
    /// Lower and upper band edges (same length as `y`), or empty.
    pub band: Vec<(f64, f64)>,
    /// Drawn dashed: a reference line (e.g. the simulated success beside the robot's).
    pub dashed: bool,
}

/// A plot panel.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Plot {
    /// Title above the axes.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// Fixed y range, or `None` to fit the data.
    pub y_range: Option<(f64, f64)>,
    /// The curves.
    pub series: Vec<Series>,
}

/// Colour cycle (colour-blind-safe Okabe–Ito).
pub const PALETTE: [[u8; 3]; 8] = [
    [0, 114, 178],
    [213, 94, 0],
    [0, 158, 115],
    [204, 121, 167],
    [230, 159, 0],
    [86, 180, 233],
    [120, 120, 120],
    [240, 228, 66],
];

/// 5×7 glyphs, one row per byte (bit 4 = leftmost column).
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [28, 18, 17, 17, 17, 18, 28],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 10, 4, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        ',' => [0, 0, 0, 0, 12, 4, 8],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '/' => [0, 1, 2, 4, 8, 16, 0],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        '_' => [0, 0, 0, 0, 0, 0, 31],
        '±' => [4, 4, 31, 4, 4, 0, 31],
        'Γ' | 'γ' => [17, 17, 10, 4, 4, 4, 4],
        _ => [0; 7],
    }
}

/// Draws `text` with its top-left corner at (x, y), `scale` pixels per font pixel.
pub fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, color: Rgb<u8>, scale: i64) {
    for (i, c) in s.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits & (16 >> col) != 0 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            put(
                                img,
                                x + (i as i64 * 6 + col) * scale + dx,
                                y + row as i64 * scale + dy,
                                color,
                            );
                        }
                    }
                }
            }
        }
    }
}

/// Width in pixels of `s` at `scale`.
pub fn text_width(s: &str, scale: i64) -> i64 {
    s.chars().count() as i64 * 6 * scale
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

fn mix(a: Rgb<u8>, b: [u8; 3], t: f64) -> Rgb<u8> {
    Rgb(core::array::from_fn(|i| {
        (a.0[i] as f64 * (1.0 - t) + b[i] as f64 * t).round() as u8
    }))
}

fn line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: Rgb<u8>, width: f64) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()) * 2.0).ceil().max(1.0) as usize;
    let r = (width / 2.0).ceil() as i64;
    for k in 0..=n {
        let t = k as f64 / n as f64;
        let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
        for dy in -r..=r {
            for dx in -r..=r {
                if ((dx * dx + dy * dy) as f64) <= (width / 2.0).powi(2) + 0.5 {
                    put(img, x.round() as i64 + dx, y.round() as i64 + dy, c);
                }
            }
        }
    }
}

/// A line drawn as 8-pixel dashes with 6-pixel gaps.
fn dashed_line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: Rgb<u8>, width: f64) {
    let len = (x1 - x0).hypot(y1 - y0);
    let (dash, gap) = (8.0, 6.0);
    let mut t = 0.0;
    while t < len {
        let e = (t + dash).min(len);
        let at = |d: f64| (x0 + (x1 - x0) * d / len, y0 + (y1 - y0) * d / len);
        line(img, at(t), at(e), c, width);
        t = e + gap;
    }
}

/// A "nice" tick step for a span.
fn tick_step(span: f64) -> f64 {
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    mag * if f < 1.5 {
        1.0
    } else if f < 3.5 {
        2.0
    } else if f < 7.5 {
        5.0
    } else {
        10.0
    }
}

fn tick_label(v: f64, step: f64) -> String {
    if v.abs() >= 10_000.0 && step >= 1000.0 {
        let k = v / 1000.0;
        if (k - k.round()).abs() < 1e-9 {
            format!("{}K", k.round() as i64)
        } else {
            format!("{k:.1}K")
        }
    } else if step >= 1.0 {
        format!("{}", v.round() as i64)
    } else {
        let digits = (-step.log10().floor()) as usize;
        format!("{v:.digits$}")
    }
}

impl Plot {
    /// Draws the panel into `img` inside the rectangle (x, y, w, h).
    pub fn draw(&self, img: &mut RgbImage, (px, py, pw, ph): (i64, i64, i64, i64)) {
        let black = Rgb([30, 30, 30]);
        let grey = Rgb([225, 225, 225]);
        let (left, right, top, bottom) = (70, 20, 30, 50);
        let (ax, ay, aw, ah) = (px + left, py + top, pw - left - right, ph - top - bottom);
        let xs = self.series.iter().flat_map(|s| s.x.iter().copied());
        let (mut x0, mut x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
        if !x0.is_finite() {
            (x0, x1) = (0.0, 1.0);
        }
        if x1 <= x0 {
            x1 = x0 + 1.0;
        }
        let (y0, y1) = self.y_range.unwrap_or_else(|| self.y_extent());
        let sx = |x: f64| ax as f64 + (x - x0) / (x1 - x0) * aw as f64;
        let sy = |y: f64| ay as f64 + (1.0 - (y - y0) / (y1 - y0)) * ah as f64;
        // Grid and ticks.
        let xstep = tick_step(x1 - x0);
        let mut t = (x0 / xstep).ceil() * xstep;
        while t <= x1 + 1e-9 * xstep {
            let x = sx(t);
            line(img, (x, ay as f64), (x, (ay + ah) as f64), grey, 1.0);
            let l = tick_label(t, xstep);
            text(img, x as i64 - text_width(&l, 1) / 2, ay + ah + 6, &l, black, 1);
            t += xstep;
        }
        let ystep = tick_step(y1 - y0);
        let mut t = (y0 / ystep).ceil() * ystep;
        while t <= y1 + 1e-9 * ystep {
            let y = sy(t);
            line(img, (ax as f64, y), ((ax + aw) as f64, y), grey, 1.0);
            let l = tick_label(t, ystep);
            text(img, ax - 6 - text_width(&l, 1), y as i64 - 3, &l, black, 1);
            t += ystep;
        }
        // Bands, then lines.
        for (k, s) in self.series.iter().enumerate() {
            let c = PALETTE[k % PALETTE.len()];
            shade_band(img, s, c, (&sx, &sy), (ay, ah), (y0, y1));
        }
        for (k, s) in self.series.iter().enumerate() {
            let c = Rgb(PALETTE[k % PALETTE.len()]);
            let pts: Vec<(f64, f64)> =
                s.x.iter()
                    .zip(&s.y)
                    .filter(|(_, y)| y.is_finite())
                    .map(|(x, y)| (sx(*x), sy(y.clamp(y0, y1))))
                    .collect();
            for w in pts.windows(2) {
                if s.dashed {
                    dashed_line(img, w[0], w[1], c, 2.0);
                } else {
                    line(img, w[0], w[1], c, 2.0);
                }
            }
            if pts.len() == 1 {
                line(img, pts[0], pts[0], c, 4.0);
            }
        }
        // Axes, labels, legend.
        line(
            img,
            (ax as f64, (ay + ah) as f64),
            ((ax + aw) as f64, (ay + ah) as f64),
            black,
            1.0,
        );
        line(img, (ax as f64, ay as f64), (ax as f64, (ay + ah) as f64), black, 1.0);
        text(
            img,
            px + (pw - text_width(&self.title, 2)) / 2,
            py + 6,
            &self.title,
            black,
            2,
        );
        text(
            img,
            ax + (aw - text_width(&self.x_label, 1)) / 2,
            ay + ah + 24,
            &self.x_label,
            black,
            1,
        );
        text(img, px + 4, ay - 14, &self.y_label, black, 1);
        for (k, s) in self.series.iter().enumerate() {
            let c = Rgb(PALETTE[k % PALETTE.len()]);
            let y = ay + 8 + k as i64 * 14;
            let x = ax + 10;
            let sample = if s.dashed { dashed_line } else { line };
            sample(
                img,
                (x as f64, (y + 3) as f64),
                ((x + 22) as f64, (y + 3) as f64),
                c,
                3.0,
            );
            text(img, x + 24, y, &s.label, black, 1);
        }
    }

    /// The series' y extent (bands included), padded by 5 %; (0, 1) when there is none.
    fn y_extent(&self) -> (f64, f64) {
        let ys = self
            .series
            .iter()
            .flat_map(|s| s.y.iter().copied().chain(s.band.iter().flat_map(|(a, b)| [*a, *b])));
        let (a, b) = ys
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
        if !a.is_finite() {
            (0.0, 1.0)
        } else if b - a < 1e-12 {
            (a - 0.5, b + 0.5)
        } else {
            let pad = 0.05 * (b - a);
            (a - pad, b + pad)
        }
    }

    /// Renders the panel alone as a `w × h` PNG.
    pub fn save(&self, out: &Path, w: u32, h: u32) -> Result<()> {
        save_grid(std::slice::from_ref(self), 1, out, w, h)
    }
}

/// Shades series `s`'s band in colour `c` between its points, clipped to the axes (`sx`, `sy`
/// map data to pixels; the axes span rows `ay` to `ay + ah` and values `y0` to `y1`).
fn shade_band(
    img: &mut RgbImage,
    s: &Series,
    c: [u8; 3],
    (sx, sy): (&dyn Fn(f64) -> f64, &dyn Fn(f64) -> f64),
    (ay, ah): (i64, i64),
    (y0, y1): (f64, f64),
) {
    if s.band.len() == s.x.len() && s.x.len() > 1 {
        for w in 0..s.x.len() - 1 {
            let (xa, xb) = (sx(s.x[w]), sx(s.x[w + 1]));
            let steps = (xb - xa).ceil().max(1.0) as usize;
            for q in 0..=steps {
                let f = q as f64 / steps as f64;
                let x = xa + (xb - xa) * f;
                let lo = s.band[w].0 + (s.band[w + 1].0 - s.band[w].0) * f;
                let hi = s.band[w].1 + (s.band[w + 1].1 - s.band[w].1) * f;
                let (ya, yb) = (sy(hi.min(y1)).max(ay as f64), sy(lo.max(y0)).min((ay + ah) as f64));
                let mut y = ya.round() as i64;
                while y <= yb.round() as i64 {
                    let xi = x.round() as i64;
                    if xi >= 0 && y >= 0 && (xi as u32) < img.width() && (y as u32) < img.height() {
                        let p = *img.get_pixel(xi as u32, y as u32);
                        img.put_pixel(xi as u32, y as u32, mix(p, c, 0.18));
                    }
                    y += 1;
                }
            }
        }
    }
}

/// Renders panels in a grid of `cols` columns, each `w × h`, as one PNG.
pub fn save_grid(panels: &[Plot], cols: usize, out: &Path, w: u32, h: u32) -> Result<()> {
    if panels.is_empty() {
        bail!("nothing to plot");
    }
    let cols = cols.max(1);
    let rows = panels.len().div_ceil(cols);
    let mut img = RgbImage::from_pixel(w * cols as u32, h * rows as u32, Rgb([255, 255, 255]));
    for (i, p) in panels.iter().enumerate() {
        let (c, r) = ((i % cols) as i64, (i / cols) as i64);
        p.draw(&mut img, (c * w as i64, r * h as i64, w as i64, h as i64));
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
    }
    img.save(out).with_context(|| format!("write {}", out.display()))
}

/// Mean and ±1 sample-std band over runs sampled at the same x (runs are cut to the shortest).
pub fn mean_band(runs: &[Vec<(f64, f64)>]) -> (Vec<f64>, Vec<f64>, Vec<(f64, f64)>) {
    let n = runs.iter().map(Vec::len).min().unwrap_or(0);
    let mut x = Vec::with_capacity(n);
    let mut y = Vec::with_capacity(n);
    let mut band = Vec::with_capacity(n);
    for i in 0..n {
        let vals: Vec<f64> = runs.iter().map(|r| r[i].1).collect();
        let (m, sd) = super::mean_std(&vals);
        x.push(runs.iter().map(|r| r[i].0).sum::<f64>() / runs.len() as f64);
        y.push(m);
        band.push((m - sd, m + sd));
    }
    (x, y, band)
}

/// `visa-train curves`: success rate against env steps for each run directory, runs of the
/// same task, learner and settings (differing only in seed) merged into a mean with a ±1 std
/// band, as in the paper's figures.
pub fn curves(dirs: &[PathBuf], out: &Path) -> Result<()> {
    type Curve = Vec<(f64, f64)>;
    // One group per configuration (its key), with its task, its label and a curve per seed.
    let mut groups: Vec<(String, String, String, Vec<Curve>)> = Vec::new();
    let success = crate::run::metrics_column("success").expect("success column");
    let mut tasks = Vec::new();
    for d in dirs {
        let cfg_path = d.join("config.json");
        let text = std::fs::read_to_string(&cfg_path).with_context(|| format!("read {}", cfg_path.display()))?;
        let value: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("parse {}", cfg_path.display()))?;
        let rows = crate::run::read_metrics(d)?;
        let pts: Vec<(f64, f64)> = rows.iter().map(|r| (r[0], 100.0 * r[success])).collect();
        let (task, key, label) = match serde_json::from_value::<crate::run::TrainConfig>(value.clone()) {
            Ok(cfg) => {
                let (key, label) = run_group(&cfg)?;
                (cfg.task, key, label)
            }
            // A run of an older build (its settings laid out otherwise): grouped by the whole
            // file less the seed, labelled by its learner.
            Err(_) => old_run_group(value).with_context(|| format!("{}: not a run's settings", cfg_path.display()))?,
        };
        tasks.push(task.clone());
        match groups.iter_mut().find(|(k, ..)| *k == key) {
            Some((.., runs)) => runs.push(pts),
            None => groups.push((key, task, label, vec![pts])),
        }
    }
    tasks.sort_unstable();
    tasks.dedup();
    let series = groups
        .into_iter()
        .map(|(_, task, mut label, runs)| {
            let (x, y, band) = mean_band(&runs);
            if tasks.len() > 1 {
                label = format!("{task} {label}");
            }
            if runs.len() > 1 {
                label += &format!(" (n={})", runs.len());
            }
            Series {
                label,
                x,
                y,
                band: if runs.len() > 1 { band } else { Vec::new() },
                dashed: false,
            }
        })
        .collect();
    let plot = Plot {
        title: if tasks.len() == 1 {
            tasks[0].clone()
        } else {
            "success".into()
        },
        x_label: "environment steps".into(),
        y_label: "success % (final step)".into(),
        y_range: Some((0.0, 100.0)),
        series,
    };
    plot.save(out, 720, 440)
}

/// The (task, group key, label) of an older build's `config.json`, one whose settings are
/// laid out otherwise than a [`crate::run::TrainConfig`].
fn old_run_group(mut value: serde_json::Value) -> Option<(String, String, String)> {
    let task = value.get("task")?.as_str()?.to_string();
    let learner = value.get("learner")?;
    let algo: crate::learners::Algo = serde_json::from_value(learner.get("algo")?.clone()).ok()?;
    // ViSA's reading, under its name of the time (`safe`, or `safe_sign` before it had five).
    let safe = ["safe", "safe_sign"]
        .iter()
        .find_map(|k| serde_json::from_value::<crate::learners::SafeObjective>(learner.get(*k)?.clone()).ok());
    let label = match safe {
        Some(safe) if algo == crate::learners::Algo::Visa => format!("{algo} {safe} (older run)"),
        _ => format!("{algo} (older run)"),
    };
    value.as_object_mut()?.remove("seed");
    Some((task, value.to_string(), label))
}

/// Which curve of [`curves`] a run belongs to, and that curve's label: runs merge when their
/// whole configuration but the seed is the same (the key is that configuration), and the
/// label names the algorithm and the settings in which it departs from the paper's.
fn run_group(cfg: &crate::run::TrainConfig) -> Result<(String, String)> {
    let mut label = cfg.learner.algo.name().to_string();
    if cfg.learner.algo == crate::learners::Algo::Visa {
        if cfg.learner.sampling.aug != crate::replay::Augmentation::Strong {
            label += &format!(" {}", cfg.learner.sampling.aug.name());
        }
        if cfg.learner.objective.safe
            != crate::learners::LearnerConfig::new(crate::learners::Algo::Visa)
                .objective
                .safe
        {
            label += &format!(" {}", cfg.learner.objective.safe);
        }
    }
    let l = &cfg.learner;
    let mut tags = String::new();
    if (l.sampling.gamma - 0.99).abs() > 1e-12 {
        tags += &format!(" g={}", l.sampling.gamma);
    }
    let widths = |h: &[usize]| h.iter().map(|w| w.to_string()).collect::<Vec<_>>().join("x");
    if l.networks.hidden != [256, 256] {
        tags += &format!(" {}", widths(&l.networks.hidden));
    }
    if l.critic_hidden() != l.networks.hidden.as_slice() {
        tags += &format!(" critic={}", widths(l.critic_hidden()));
    }
    if l.sampling.symmetry {
        tags += " sym";
    }
    if l.networks.angle_octaves > 0 {
        tags += &format!(" oct={}", l.networks.angle_octaves);
    }
    // The simulator's settings, which split curves as much as the learner's do.
    if cfg.random_dynamics {
        tags += " random-dynamics";
    }
    if cfg.gaps == dclaw_sim::Gaps::robust() {
        tags += " robust";
    } else if cfg.gaps.any() {
        tags += " gaps";
    }
    if cfg.plant.is_some() {
        tags += " plant";
    }
    if cfg.reset_pose {
        tags += " reset-pose";
    }
    let unseeded = crate::run::TrainConfig { seed: 0, ..cfg.clone() };
    let key = serde_json::to_string(&unseeded).context("encode a run's settings")?;
    Ok((key, label + &tags))
}

/// A line plot of column `y` against column `x` of a CSV file with a header, one series per
/// distinct value of `label` (or one series), and the mean with a ±1 std band over rows that
/// share `x` within a series when `band` is set.
pub fn csv_plot(csv: &Path, x: &str, y: &str, label: Option<&str>, band: bool, title: &str, out: &Path) -> Result<()> {
    let mut reader = ::csv::Reader::from_path(csv).with_context(|| format!("read {}", csv.display()))?;
    let header = reader
        .headers()
        .with_context(|| format!("{}: the header", csv.display()))?
        .clone();
    let col = |n: &str| {
        header.iter().position(|h| h == n).with_context(|| {
            format!(
                "{}: no column `{n}` (has {})",
                csv.display(),
                header.iter().collect::<Vec<_>>().join(", ")
            )
        })
    };
    let (xi, yi) = (col(x)?, col(y)?);
    let li = label.map(col).transpose()?;
    let mut groups: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for (n, record) in reader.records().enumerate() {
        let f = record.with_context(|| format!("{} record {}", csv.display(), n + 1))?;
        let line = f.position().map_or(n as u64 + 2, |p| p.line());
        let num = |i: usize| -> Result<f64> {
            f.get(i)
                .and_then(|v| v.trim().parse().ok())
                .with_context(|| format!("{} line {line}: column `{}` is not a number", csv.display(), &header[i]))
        };
        let key = li.map_or(String::new(), |i| f.get(i).unwrap_or("").to_string());
        let p = (num(xi)?, num(yi)?);
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, v)) => v.push(p),
            None => groups.push((key, vec![p])),
        }
    }
    let series = groups
        .into_iter()
        .map(|(key, mut pts)| {
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut xs: Vec<f64> = pts.iter().map(|p| p.0).collect();
            xs.dedup();
            let (mut ys, mut bs) = (Vec::new(), Vec::new());
            for x in &xs {
                let v: Vec<f64> = pts.iter().filter(|p| p.0 == *x).map(|p| p.1).collect();
                let (m, sd) = super::mean_std(&v);
                ys.push(m);
                bs.push((m - sd, m + sd));
            }
            Series {
                label: if key.is_empty() {
                    y.to_string()
                } else {
                    format!("{} {key}", label.unwrap_or(""))
                },
                x: xs,
                y: ys,
                band: if band { bs } else { Vec::new() },
                dashed: false,
            }
        })
        .collect();
    Plot {
        title: title.to_string(),
        x_label: x.to_string(),
        y_label: y.to_string(),
        y_range: None,
        series,
    }
    .save(out, 720, 440)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An older build's config.json (flat learner settings, `safe_sign`) still groups and is
    /// labelled by learner and reading; seeds merge, other settings do not.
    #[test]
    fn older_runs_group_by_their_settings_less_the_seed() {
        let old = |seed: u64, gamma: f64| {
            serde_json::json!({"task": "dclaw-turn-uniform", "seed": seed,
                "learner": {"algo": "Visa", "safe_sign": "Ours", "gamma": gamma, "mirror": false}})
        };
        let (task, key0, label) = old_run_group(old(0, 0.99)).unwrap();
        assert_eq!(
            (task.as_str(), label.as_str()),
            ("dclaw-turn-uniform", "visa ours (older run)")
        );
        assert_eq!(old_run_group(old(1, 0.99)).unwrap().1, key0);
        assert_ne!(old_run_group(old(0, 0.95)).unwrap().1, key0);
        assert!(old_run_group(serde_json::json!({"task": "x"})).is_none());
    }

    /// A run's `config.json` from before the learner stored its widths (and before the
    /// reset-pose start) reads as a run's settings, the same as today's run of its command
    /// but the seed: one curve with it, not an "older run" beside it.
    #[test]
    fn a_run_without_widths_merges_with_todays_run_of_its_command() {
        let learner = crate::learners::LearnerConfig::main_job(crate::learners::Algo::CrlCpc);
        let mut cfg = crate::run::TrainConfig::new(dclaw_sim::Task::TurnUniform, learner);
        cfg.seed = 2;
        let mut before = serde_json::to_value(&cfg).unwrap();
        let obj = before.as_object_mut().unwrap();
        obj.remove("reset_pose");
        obj.get_mut("learner")
            .unwrap()
            .as_object_mut()
            .unwrap()
            .remove("dims")
            .unwrap();
        let read: crate::run::TrainConfig = serde_json::from_value(before).unwrap();
        cfg.seed = 0;
        assert_eq!(run_group(&read).unwrap(), run_group(&cfg).unwrap());
    }

    /// A user's CSV with quoted fields (a label holding a comma, a quoted number) plots with
    /// the band over the rows that share x; a column that is not a number is named.
    #[test]
    fn plot_csv_reads_quoted_fields_and_names_bad_columns() {
        let dir = std::env::temp_dir().join(format!("visa-plot-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("rounds.csv");
        std::fs::write(
            &csv,
            "round,success,claw\n0,\"0.5\",\"weak, gain 1.2\"\n0,0.7,\"weak, gain 1.2\"\n1,0.8,\"weak, gain 1.2\"\n0,0.4,nominal\n",
        )
        .unwrap();
        let out = dir.join("rounds.png");
        csv_plot(&csv, "round", "success", Some("claw"), true, "rounds", &out).unwrap();
        assert!(image::open(&out).is_ok());
        let err = csv_plot(&csv, "round", "claw", None, false, "bad", &out).unwrap_err();
        assert!(format!("{err:#}").contains("column `claw` is not a number"), "{err:#}");
        let err = csv_plot(&csv, "round", "nothing", None, false, "bad", &out).unwrap_err();
        assert!(
            format!("{err:#}").contains("no column `nothing` (has round, success, claw)"),
            "{err:#}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Seeds merge into one curve; any other difference splits them, and the labels of our
    /// additions say which is which.
    #[test]
    fn runs_merge_over_seeds_only() {
        use crate::learners::{Algo, LearnerConfig};
        let base = crate::run::TrainConfig::new(dclaw_sim::Task::TurnUniform, LearnerConfig::new(Algo::Visa));
        let other_seed = crate::run::TrainConfig {
            seed: 4,
            ..base.clone()
        };
        let mut sym = base.clone();
        sym.learner.sampling.symmetry = true;
        sym.learner.networks.angle_octaves = 3;
        let mut longer = base.clone();
        longer.env_steps += 1;
        let (k0, l0) = run_group(&base).unwrap();
        assert_eq!(run_group(&other_seed).unwrap(), (k0.clone(), l0.clone()));
        let (k1, l1) = run_group(&sym).unwrap();
        assert_ne!(k0, k1);
        assert_eq!((l0.as_str(), l1.as_str()), ("visa", "visa sym oct=3"));
        assert_ne!(run_group(&longer).unwrap().0, k0);
        let mut claw = base.clone();
        claw.reset_pose = true;
        claw.gaps = dclaw_sim::Gaps::robust();
        let (k2, l2) = run_group(&claw).unwrap();
        assert_ne!(k2, k0);
        assert_eq!(l2, "visa robust reset-pose");
    }

    #[test]
    fn mean_band_is_mean_and_std() {
        let runs = vec![vec![(0.0, 1.0), (1.0, 2.0)], vec![(0.0, 3.0), (1.0, 2.0), (2.0, 9.0)]];
        let (x, y, b) = mean_band(&runs);
        assert_eq!(x, vec![0.0, 1.0]);
        assert_eq!(y, vec![2.0, 2.0]);
        // 1 and 3: the sample std is √2 (the population one would be 1).
        let r2 = std::f64::consts::SQRT_2;
        assert_eq!(b, vec![(2.0 - r2, 2.0 + r2), (2.0, 2.0)]);
    }

    #[test]
    fn a_plot_draws_its_series_in_their_colours() {
        let p = Plot {
            title: "T".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            y_range: None,
            series: vec![Series {
                label: "a".into(),
                x: vec![0.0, 1.0],
                y: vec![0.0, 1.0],
                band: vec![],
                dashed: false,
            }],
        };
        let mut img = RgbImage::from_pixel(300, 200, Rgb([255, 255, 255]));
        p.draw(&mut img, (0, 0, 300, 200));
        let c = Rgb(PALETTE[0]);
        assert!(img.pixels().filter(|px| **px == c).count() > 100, "the line is drawn");
        assert_eq!(tick_label(20_000.0, 5000.0), "20K");
        assert_eq!(tick_label(0.25, 0.05), "0.25");
    }
}
