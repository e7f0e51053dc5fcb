//! `aerl plot`: figures of run directories, as PNG and SVG.
//!
//! - `return_vs_steps`, `return_vs_updates`, `return_vs_time`: the best individual's return
//!   against environment steps, SAC updates and wall time, mean over the seeds of each task and
//!   preset with a min-max band (paper Fig. 3); presets without SAC are left out of the updates one;
//! - `population`: the population's best, mean and worst fitness per generation (Fig. 6), for
//!   presets with a population;
//! - `kinds`: each kind's (RL, crossover, ES) best and median fitness per generation, and the
//!   evaluation returns of the unmutated ES mean and of the SAC actor, for runs whose rows label
//!   their individuals;
//! - `adaptive`: `N_RL`, `RL_Flag`, lambda and alpha per generation, each only where it moved.
//!
//! Ticks are integers or SI counts (`200k`, `1.2M`), with as many decimals as the axis needs. Each
//! panel's legend sits in the corner where it hides the least of its curves.
//!
//! Curves of several seeds are put on one grid (100 points up to the shortest seed's end) by
//! linear interpolation before the mean, min and max are taken.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::config::Config;
use crate::figures::report::si;
use crate::outputs::metrics::{field, read_rows};

/// One curve with its band.
struct Series {
    label: String,
    x: Vec<f64>,
    mean: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
}

/// A panel: title, axis labels, curves.
struct Panel {
    title: String,
    x_label: String,
    y_label: String,
    series: Vec<Series>,
}

/// A tick label for `v` on an axis spanning `range`: SI counts from 10,000 up, else as many
/// decimals as ticks about a fifth of the range apart need (none for integers).
fn tick(v: f64, range: f64) -> String {
    if v.abs() >= 1e4 {
        return si(v);
    }
    let decimals = (-(range / 5.0).log10().floor()).clamp(0.0, 6.0) as usize;
    let text = format!("{v:.decimals$}");
    if text.starts_with('-') && text[1..].chars().all(|c| c == '0' || c == '.') { text[1..].to_string() } else { text }
}

/// Whether every value of every series is the same (a panel that would show nothing).
fn flat(series: &[Series]) -> bool {
    let mut all = series.iter().flat_map(|s| s.lo.iter().chain(&s.hi));
    let first = all.next();
    first.is_none_or(|f| all.all(|v| v == f))
}

/// The font every figure uses: `$AERL_FONT`, or DejaVu Sans where Debian puts it.
fn load_font() -> anyhow::Result<()> {
    static DONE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        let candidates: Vec<PathBuf> = std::env::var_os("AERL_FONT")
            .map(PathBuf::from)
            .into_iter()
            .chain(["/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf", "/usr/share/fonts/TTF/DejaVuSans.ttf"].map(PathBuf::from))
            .collect();
        let path = candidates.iter().find(|p| p.is_file()).ok_or_else(|| {
            "no TrueType font for the figures: install DejaVu (Debian: apt-get install fonts-dejavu-core) or set AERL_FONT=FILE.ttf".to_string()
        })?;
        let bytes: &'static [u8] = Box::leak(std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).map_err(|_| format!("{} is not a usable font", path.display()))
    })
    .clone()
    .map_err(anyhow::Error::msg)
}

/// Piecewise-linear interpolation of `(xs, ys)` (xs ascending) at `x`.
fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    match xs.iter().position(|&v| v >= x) {
        None => *ys.last().unwrap(),
        Some(0) => ys[0],
        Some(i) => {
            let (x0, x1, y0, y1) = (xs[i - 1], xs[i], ys[i - 1], ys[i]);
            if x1 == x0 { y1 } else { y0 + (y1 - y0) * (x - x0) / (x1 - x0) }
        }
    }
}

/// Mean and min-max over curves `(xs, ys)`, on a grid of 100 points up to the shortest end.
fn band(label: String, curves: &[(Vec<f64>, Vec<f64>)]) -> Series {
    let end = curves.iter().map(|(x, _)| *x.last().unwrap()).fold(f64::INFINITY, f64::min);
    let start = curves.iter().map(|(x, _)| x[0]).fold(f64::NEG_INFINITY, f64::max).min(end);
    let grid: Vec<f64> = (0..100).map(|i| start + (end - start) * i as f64 / 99.0).collect();
    let at: Vec<Vec<f64>> = grid.iter().map(|&g| curves.iter().map(|(x, y)| interpolate(x, y, g)).collect()).collect();
    Series {
        label,
        mean: at.iter().map(|v| v.iter().sum::<f64>() / v.len() as f64).collect(),
        lo: at.iter().map(|v| v.iter().cloned().fold(f64::INFINITY, f64::min)).collect(),
        hi: at.iter().map(|v| v.iter().cloned().fold(f64::NEG_INFINITY, f64::max)).collect(),
        x: grid,
    }
}

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &Panel) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("drawing failed: {e:?}");
    let all =
        |f: fn(&Series) -> &Vec<f64>| p.series.iter().flat_map(move |s| f(s).iter().cloned()).filter(|v| v.is_finite());
    let (x0, x1) = (all(|s| &s.x).fold(f64::INFINITY, f64::min), all(|s| &s.x).fold(f64::NEG_INFINITY, f64::max));
    let (y0, y1) = (all(|s| &s.lo).fold(f64::INFINITY, f64::min), all(|s| &s.hi).fold(f64::NEG_INFINITY, f64::max));
    anyhow::ensure!(x0.is_finite() && y0.is_finite(), "nothing to draw in {:?}", p.title);
    // Counts (N_RL, RL_Flag of one seed) get integer ticks and half a step of room either side.
    let y_counted = p.series.iter().all(|s| s.lo.iter().chain(&s.hi).all(|v| v.fract() == 0.0));
    let pad = if y_counted { 0.5 } else { ((y1 - y0) * 0.05).max(1e-9) };
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1.max(x0 + 1e-9), (y0 - pad)..(y1 + pad))
        .map_err(err)?;
    let (x_range, y_range) = (x1 - x0, y1 - y0 + 2.0 * pad);
    // Generations are counted: integer ticks, at most one per generation.
    let x_counted = p.x_label == "generation";
    let integer = |v: f64| if (v - v.round()).abs() < 1e-6 { format!("{v:.0}") } else { String::new() };
    let x_tick = move |v: &f64| if x_counted { integer(*v) } else { tick(*v, x_range) };
    let y_tick = move |v: &f64| if y_counted && y_range < 1e4 { integer(*v) } else { tick(*v, y_range) };
    let y_labels = if y_counted { (y1 - y0 + 1.0).clamp(2.0, 10.0) as usize } else { 10 };
    chart
        .configure_mesh()
        .x_labels(if x_counted { (x_range as usize + 1).min(10) } else { 10 })
        .y_labels(y_labels)
        .x_desc(p.x_label.as_str())
        .y_desc(p.y_label.as_str())
        .x_label_formatter(&x_tick)
        .y_label_formatter(&y_tick)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(err)?;
    for (i, s) in p.series.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        if s.lo != s.hi {
            let ring: Vec<(f64, f64)> =
                s.x.iter()
                    .cloned()
                    .zip(s.hi.iter().cloned())
                    .chain(s.x.iter().cloned().zip(s.lo.iter().cloned()).rev())
                    .collect();
            chart.draw_series(std::iter::once(Polygon::new(ring, color.mix(0.2).filled()))).map_err(err)?;
        }
        chart
            .draw_series(LineSeries::new(s.x.iter().cloned().zip(s.mean.iter().cloned()), color.stroke_width(2)))
            .map_err(err)?
            .label(s.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
    }
    let corner = legend_corner(p, chart.plotting_area().dim_in_pixel(), (x0, x1), (y0 - pad, y1 + pad));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 12))
        .position(corner)
        .draw()
        .map_err(err)?;
    Ok(())
}

/// The corner of the plot where the legend hides the least of the curves: the one whose box (the
/// legend's size, from its rows and longest label, against the plotting area's `pixels`) holds
/// the fewest points, a point on a mean line counting twice a point only inside a band. Ties
/// keep the lower right.
fn legend_corner(p: &Panel, pixels: (u32, u32), xs: (f64, f64), ys: (f64, f64)) -> SeriesLabelPosition {
    let (plot_w, plot_h) = (f64::from(pixels.0.max(1)), f64::from(pixels.1.max(1)));
    let longest = p.series.iter().map(|s| s.label.chars().count()).max().unwrap_or(0) as f64;
    let w = ((longest * 7.0 + 40.0) / plot_w).min(1.0) * (xs.1 - xs.0);
    let h = ((p.series.len() as f64 * 17.0 + 10.0) / plot_h).min(1.0) * (ys.1 - ys.0);
    let cost = |(left, bottom): (bool, bool)| -> usize {
        let (bx0, by0) = (if left { xs.0 } else { xs.1 - w }, if bottom { ys.0 } else { ys.1 - h });
        let (bx1, by1) = (bx0 + w, by0 + h);
        let mut n = 0;
        for s in &p.series {
            for i in (0..s.x.len()).filter(|&i| (bx0..=bx1).contains(&s.x[i])) {
                if (by0..=by1).contains(&s.mean[i]) {
                    n += 2;
                } else if s.lo[i] <= by1 && s.hi[i] >= by0 {
                    n += 1;
                }
            }
        }
        n
    };
    [
        ((false, true), SeriesLabelPosition::LowerRight),
        ((true, false), SeriesLabelPosition::UpperLeft),
        ((false, false), SeriesLabelPosition::UpperRight),
        ((true, true), SeriesLabelPosition::LowerLeft),
    ]
    .into_iter()
    .min_by_key(|(corner, _)| cost(*corner))
    .map(|(_, pos)| pos)
    .unwrap()
}

/// Draws `panels` stacked in a grid of `cols` columns, as `out.png` and `out.svg`.
fn figure(out: &Path, panels: &[Panel], cols: usize) -> anyhow::Result<()> {
    let rows = panels.len().div_ceil(cols);
    let size = (640 * cols as u32, 420 * rows as u32);
    fn render<DB: DrawingBackend>(
        root: DrawingArea<DB, Shift>,
        panels: &[Panel],
        rows: usize,
        cols: usize,
    ) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("drawing failed: {e:?}"))?;
        for (area, p) in root.split_evenly((rows, cols)).iter().zip(panels) {
            draw_panel(area, p)?;
        }
        root.present().map_err(|e| anyhow::anyhow!("cannot write the figure: {e:?}"))
    }
    let png = out.with_extension("png");
    render(BitMapBackend::new(&png, size).into_drawing_area(), panels, rows, cols)
        .with_context(|| format!("{}", png.display()))?;
    let svg = out.with_extension("svg");
    render(SVGBackend::new(&svg, size).into_drawing_area(), panels, rows, cols)
        .with_context(|| format!("{}", svg.display()))?;
    Ok(())
}

/// One run's curves of the fields it needs.
struct RunCurves {
    cfg: Config,
    rows: Vec<serde_json::Map<String, serde_json::Value>>,
}

impl RunCurves {
    fn column(&self, key: &str) -> anyhow::Result<Vec<f64>> {
        self.rows.iter().map(|r| field(r, key)).collect()
    }

    /// Whether the rows label every individual with its kind (runs before that field do not).
    fn has_kinds(&self) -> bool {
        self.rows.iter().all(|r| r.get("kinds").is_some_and(serde_json::Value::is_array))
    }

    /// `(generation, statistic of the fitness of the individuals of `kind`)` for every generation
    /// that has individuals of it.
    fn kind_curve(&self, kind: &str, stat: fn(&mut [f64]) -> f64) -> (Vec<f64>, Vec<f64>) {
        let mut out = (Vec::new(), Vec::new());
        for r in &self.rows {
            let (Some(fit), Some(kinds)) =
                (r.get("fitness").and_then(|v| v.as_array()), r.get("kinds").and_then(|v| v.as_array()))
            else {
                continue;
            };
            let mut of: Vec<f64> = fit
                .iter()
                .zip(kinds)
                .filter(|(_, k)| k.as_str() == Some(kind))
                .filter_map(|(f, _)| f.as_f64())
                .collect();
            if let (false, Ok(g)) = (of.is_empty(), field(r, "generation")) {
                out.0.push(g);
                out.1.push(stat(&mut of));
            }
        }
        out
    }

    /// `(generation, return)` of the generations that hold the evaluation `key` (`mean_return`,
    /// `actor_return`).
    fn evaluations(&self, key: &str) -> (Vec<f64>, Vec<f64>) {
        self.rows.iter().filter_map(|r| Some((field(r, "generation").ok()?, r.get(key)?.as_f64()?))).unzip()
    }
}

/// The largest value.
fn best(v: &mut [f64]) -> f64 {
    v.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
}

/// The median (the mean of the middle two for an even count).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 }
}

/// A panel of each kind's best and median fitness and the ES mean's return per generation, for
/// the runs of `rs` (seeds of one task and preset) that label their individuals.
fn kinds_panel(title: &str, rs: &[RunCurves]) -> Option<Panel> {
    let labelled: Vec<&RunCurves> = rs.iter().filter(|r| r.has_kinds()).collect();
    let mut series = Vec::new();
    let mut add = |name: String, curves: Vec<(Vec<f64>, Vec<f64>)>| {
        let curves: Vec<_> = curves.into_iter().filter(|(x, _)| !x.is_empty()).collect();
        if !curves.is_empty() {
            series.push(band(name, &curves));
        }
    };
    for (kind, name) in [("rl", "RL"), ("cx", "crossover"), ("es", "ES")] {
        add(format!("{name} best"), labelled.iter().map(|r| r.kind_curve(kind, best)).collect());
        add(format!("{name} median"), labelled.iter().map(|r| r.kind_curve(kind, median)).collect());
    }
    add("ES mean (unmutated)".into(), labelled.iter().map(|r| r.evaluations("mean_return")).collect());
    add("SAC actor (deterministic)".into(), labelled.iter().map(|r| r.evaluations("actor_return")).collect());
    (!series.is_empty()).then(|| Panel {
        title: format!("{title}: fitness by kind"),
        x_label: "generation".into(),
        y_label: "return".into(),
        series,
    })
}

/// Writes every figure of `runs` into `out_dir`; returns the files written.
pub fn plot(runs: &[PathBuf], out_dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    load_font()?;
    std::fs::create_dir_all(out_dir).with_context(|| format!("cannot create {}", out_dir.display()))?;
    let mut groups: BTreeMap<(String, String), Vec<RunCurves>> = BTreeMap::new();
    for dir in runs {
        let cfg = Config::from_file(&dir.join("config.toml"))?;
        let rows = read_rows(dir)?;
        anyhow::ensure!(!rows.is_empty(), "{} has no metrics rows yet", dir.display());
        groups.entry((cfg.env.clone(), cfg.preset.clone())).or_default().push(RunCurves { cfg, rows });
    }
    let label = |rs: &[RunCurves]| {
        format!("{} {} ({} seed{})", rs[0].cfg.preset, rs[0].cfg.env, rs.len(), if rs.len() == 1 { "" } else { "s" })
    };
    let curves = |rs: &[RunCurves], x: &str, y: &str| -> anyhow::Result<Vec<(Vec<f64>, Vec<f64>)>> {
        rs.iter().map(|r| Ok((r.column(x)?, r.column(y)?))).collect()
    };
    let envs: Vec<String> = {
        let mut e: Vec<String> = groups.keys().map(|(e, _)| e.clone()).collect();
        e.dedup();
        e
    };
    let mut written = Vec::new();
    for (name, x, x_label) in [
        ("return_vs_steps", "env_steps", "environment steps"),
        ("return_vs_updates", "sac_updates", "SAC updates"),
        ("return_vs_time", "wall_time_s", "wall time (s)"),
    ] {
        let mut panels = Vec::new();
        for env in &envs {
            let mut series = Vec::new();
            for ((e, _), rs) in &groups {
                if e == env && (x != "sac_updates" || rs[0].cfg.uses_sac()) {
                    series.push(band(label(rs), &curves(rs, x, "best_fitness")?));
                }
            }
            if !series.is_empty() {
                panels.push(Panel {
                    title: format!("{env}: best return"),
                    x_label: x_label.into(),
                    y_label: "return".into(),
                    series,
                });
            }
        }
        if panels.is_empty() {
            continue;
        }
        let out = out_dir.join(name);
        figure(&out, &panels, 1)?;
        written.extend([out.with_extension("png"), out.with_extension("svg")]);
    }
    // Per generation: the population (Fig. 6) and the adaptive quantities.
    let per_gen = |rs: &[RunCurves], y: &str, label: String| -> anyhow::Result<Series> {
        Ok(band(label, &curves(rs, "generation", y)?))
    };
    let mut population = Vec::new();
    let mut kinds = Vec::new();
    let mut adaptive = Vec::new();
    for rs in groups.values() {
        let title = label(rs);
        if !rs[0].cfg.uses_population() {
            // `sac` has no population: its fitness is the actor's evaluation episodes.
        } else {
            population.push(Panel {
                title: format!("{title}: population"),
                x_label: "generation".into(),
                y_label: "fitness".into(),
                series: vec![
                    per_gen(rs, "best_fitness", "best".into())?,
                    per_gen(rs, "mean_fitness", "mean".into())?,
                    per_gen(rs, "worst_fitness", "worst".into())?,
                ],
            });
            kinds.extend(kinds_panel(&title, rs));
        }
        for (key, name) in [("n_rl", "N_RL"), ("rl_flag", "RL_Flag"), ("lambda", "lambda"), ("alpha", "alpha")] {
            let series = vec![per_gen(rs, key, name.into())?];
            // A quantity the preset does not have, or that never moved (N_RL of esac), gets no panel.
            if !flat(&series) {
                adaptive.push(Panel {
                    title: format!("{title}: {name}"),
                    x_label: "generation".into(),
                    y_label: name.into(),
                    series,
                });
            }
        }
    }
    for (name, panels, cols) in [("population", population, 1), ("kinds", kinds, 1), ("adaptive", adaptive, 2)] {
        if panels.is_empty() {
            continue;
        }
        let out = out_dir.join(name);
        figure(&out, &panels, cols)?;
        written.extend([out.with_extension("png"), out.with_extension("svg")]);
    }
    Ok(written)
}

/// Parameter diversity (paper Fig. 7, 8): the t-SNE embedding of every first-layer snapshot of
/// each run, coloured by kind of individual, as `diversity-RUN.png` and `.svg` in `out_dir`.
pub fn diversity(runs: &[PathBuf], out_dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    load_font()?;
    std::fs::create_dir_all(out_dir).with_context(|| format!("cannot create {}", out_dir.display()))?;
    let mut written = Vec::new();
    for dir in runs {
        let mut snaps = crate::outputs::diversity::read(dir)?;
        anyhow::ensure!(
            snaps.len() >= 2,
            "{} has no diversity snapshots (they are written every diversity_every generations)",
            dir.display()
        );
        // t-SNE is O(n^2): keep at most 1,500 points, evenly.
        if snaps.len() > 1500 {
            let step = snaps.len() as f64 / 1500.0;
            snaps = (0..1500).map(|k| snaps[(k as f64 * step) as usize].clone()).collect();
        }
        let x: Vec<Vec<f32>> = snaps.iter().map(|s| s.fc1.clone()).collect();
        let y = crate::figures::tsne::tsne(&x, 30.0, 750, 0);
        let name = dir.file_name().map_or("run".into(), |n| n.to_string_lossy().into_owned());
        let out = out_dir.join(format!("diversity-{name}"));
        let title = format!(
            "{name}: t-SNE of first-layer parameters, generations {}-{}",
            snaps[0].generation,
            snaps.last().unwrap().generation
        );
        fn render<DB: DrawingBackend>(
            root: DrawingArea<DB, Shift>,
            title: &str,
            snaps: &[crate::outputs::diversity::Snapshot],
            y: &[[f64; 2]],
        ) -> anyhow::Result<()>
        where
            DB::ErrorType: 'static,
        {
            let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("drawing failed: {e:?}");
            root.fill(&WHITE).map_err(err)?;
            let (x0, x1) = (
                y.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min),
                y.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max),
            );
            let (y0, y1) = (
                y.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min),
                y.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max),
            );
            let mut chart = ChartBuilder::on(&root)
                .caption(title, ("sans-serif", 16))
                .margin(10)
                .x_label_area_size(30)
                .y_label_area_size(40)
                .build_cartesian_2d(x0..x1.max(x0 + 1e-9), y0..y1.max(y0 + 1e-9))
                .map_err(err)?;
            chart.configure_mesh().label_style(("sans-serif", 11)).draw().map_err(err)?;
            for (i, kind) in ["es", "cx", "rl"].into_iter().enumerate() {
                let color = Palette99::pick(i).to_rgba();
                let pts: Vec<(f64, f64)> =
                    snaps.iter().zip(y).filter(|(s, _)| s.kind == kind).map(|(_, p)| (p[0], p[1])).collect();
                if pts.is_empty() {
                    continue;
                }
                chart
                    .draw_series(pts.into_iter().map(|p| Circle::new(p, 3, color.filled())))
                    .map_err(err)?
                    .label(kind)
                    .legend(move |(x, y)| Circle::new((x + 6, y), 4, color.filled()));
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 12))
                .draw()
                .map_err(err)?;
            root.present().map_err(|e| anyhow::anyhow!("cannot write the figure: {e:?}"))
        }
        let png = out.with_extension("png");
        render(BitMapBackend::new(&png, (800, 640)).into_drawing_area(), &title, &snaps, &y)
            .with_context(|| format!("{}", png.display()))?;
        let svg = out.with_extension("svg");
        render(SVGBackend::new(&svg, (800, 640)).into_drawing_area(), &title, &snaps, &y)
            .with_context(|| format!("{}", svg.display()))?;
        written.extend([png, svg]);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_interpolate_onto_one_grid() {
        let s = band("x".into(), &[(vec![0.0, 10.0], vec![0.0, 10.0]), (vec![0.0, 5.0, 20.0], vec![2.0, 2.0, 2.0])]);
        assert_eq!(s.x.len(), 100);
        assert_eq!((s.x[0], s.x[99]), (0.0, 10.0));
        assert_eq!((s.lo[0], s.hi[0], s.mean[0]), (0.0, 2.0, 1.0));
        assert_eq!((s.lo[99], s.hi[99], s.mean[99]), (2.0, 10.0, 6.0));
        assert_eq!(interpolate(&[0.0, 2.0], &[0.0, 4.0], 1.0), 2.0);
    }

    #[test]
    fn kind_curves_take_each_generations_individuals_of_one_kind() {
        let rows: Vec<serde_json::Map<String, serde_json::Value>> = [
            r#"{"generation": 0, "fitness": [5, 1, 3, 4], "kinds": ["rl", "rl", "es", "es"], "mean_return": 2.5}"#,
            r#"{"generation": 1, "fitness": [7, 2, 9], "kinds": ["rl", "rl", "rl"], "mean_return": null}"#,
        ]
        .iter()
        .map(|t| serde_json::from_str(t).unwrap())
        .collect();
        let run = RunCurves { cfg: Config::preset("aesac").unwrap(), rows };
        assert!(run.has_kinds());
        assert_eq!(run.kind_curve("rl", best), (vec![0.0, 1.0], vec![5.0, 9.0]));
        assert_eq!(run.kind_curve("rl", median), (vec![0.0, 1.0], vec![3.0, 7.0]));
        assert_eq!(run.kind_curve("es", median), (vec![0.0], vec![3.5]));
        assert_eq!(run.kind_curve("cx", best), (vec![], vec![]));
        assert_eq!(run.evaluations("mean_return"), (vec![0.0], vec![2.5]));
        assert_eq!(run.evaluations("actor_return"), (vec![], vec![]), "rows without the field");
        let old = RunCurves {
            cfg: Config::preset("aesac").unwrap(),
            rows: vec![serde_json::from_str(r#"{"generation": 0, "fitness": [1]}"#).unwrap()],
        };
        assert!(!old.has_kinds());
        assert!(kinds_panel("old", &[old]).is_none(), "a run without kinds gets no kinds panel");
    }

    #[test]
    fn the_legend_goes_to_the_emptiest_corner() {
        let line = |ys: [f64; 2]| {
            let x: Vec<f64> = (0..100).map(|i| i as f64 / 99.0).collect();
            let y: Vec<f64> = x.iter().map(|t| ys[0] + (ys[1] - ys[0]) * t).collect();
            Series { label: "curve".into(), x, mean: y.clone(), lo: y.clone(), hi: y }
        };
        let at = |ys: [f64; 2]| {
            let p =
                Panel { title: String::new(), x_label: String::new(), y_label: String::new(), series: vec![line(ys)] };
            legend_corner(&p, (570, 340), (0.0, 1.0), (0.0, 1.0))
        };
        assert!(
            matches!(at([0.0, 1.0]), SeriesLabelPosition::LowerRight),
            "a rising curve leaves the lower right free"
        );
        assert!(matches!(at([1.0, 0.0]), SeriesLabelPosition::UpperRight), "a falling one the upper right");
        assert!(matches!(at([0.0, 0.0]), SeriesLabelPosition::UpperLeft), "a flat one along the floor the top");
        assert!(matches!(at([1.0, 1.0]), SeriesLabelPosition::LowerRight), "one along the ceiling the bottom");
    }

    #[test]
    fn ticks_are_integers_si_counts_or_as_fine_as_the_axis() {
        assert_eq!(tick(200_000.0, 1e6), "200k");
        assert_eq!(tick(1_200_000.0, 2e6), "1.2M");
        assert_eq!(tick(3.0, 10.0), "3");
        assert_eq!(tick(4500.0, 6000.0), "4500");
        assert_eq!(tick(0.03, 0.05), "0.03");
        assert_eq!(tick(-0.0001, 0.5), "0.0");
        assert_eq!(si(950.0), "950");
        assert_eq!(si(12_500.0), "12.5k");
        assert_eq!(si(100_000.0), "100k");
    }
}
