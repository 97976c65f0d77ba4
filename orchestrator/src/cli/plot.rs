//! PNG charts of `hrl plot`, drawn with plotters into an RGB buffer and encoded with `png`:
//!
//! - `learning-curves.png`: the actors' real episode return (or another metric the learner
//!   logs) against env steps, several jobs of one agent (seeds) drawn as their mean with a
//!   min-max band; then `model_loss` and the imagined return ([`RETURN_METRICS`]) against the
//!   learner step, one line per Train/FineTune job;
//! - `return-vs-speed.png`: an Evaluate job's mean `return` per suite entry against the
//!   entry's target speed (`v_target`, else its first parameter), one line per job;
//! - `trajectories.png`: navigation evaluations seen from above, one square panel per job
//!   and suite entry: the walls, each episode's torso path, its start and the targets.
//!
//! Text uses DejaVu Sans, read at run time from [`FONT_PATH`] (Debian `fonts-dejavu-core`).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use thiserror::Error;

/// The font every chart's text is drawn with.
pub const FONT_PATH: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";
/// Learner metrics plotted as "return", the first one a job has: the agent's imagined
/// returns (DreamerV3 `imag_return`, Director's worker `worker_return`).
pub const RETURN_METRICS: &[&str] = &["return", "imag_return", "worker_return"];
/// The learner metric `learning-curves.png` draws first by default: the mean return of the
/// actors' episodes that finished since the previous record.
pub const EPISODE_RETURN: &str = "episode_return";
/// The x axis of that panel: steps the actors took (replay received), over all actors.
pub const ENV_STEPS: &str = "env_steps";
/// Points on the common x grid of a seed band.
const BAND_POINTS: usize = 60;

const SIZE: (u32, u32) = (1000, 700);

#[derive(Debug, Error)]
pub enum PlotError {
    #[error(
        "the chart font {path} is missing: install the Debian package fonts-dejavu-core \
         (apt-get install fonts-dejavu-core)"
    )]
    FontMissing { path: PathBuf },
    /// The font could not be registered (the message of the first attempt).
    #[error("{0}")]
    Font(String),
    #[error("drawing {path}: {reason}")]
    Draw { path: PathBuf, reason: String },
    #[error("writing {path}: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error("{0}")]
    NoData(String),
}

/// One line of a chart: a label and its points, in x order; optionally a shaded band
/// `(x, low, high)` around it (the spread over seeds).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub band: Vec<(f64, f64, f64)>,
}

/// One Train or FineTune job's learner metric rows, for `learning-curves.png`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CurveJob {
    pub id: String,
    /// Jobs of one agent are the seeds of one curve.
    pub agent: Option<String>,
    /// Env steps per agent step (the job's `action_repeat`; by default DreamerV3 2, Director 1): the rows' `env_steps` count the
    /// actors' agent steps, and curves are drawn against environment steps.
    pub action_repeat: u32,
    pub rows: Vec<hrl_proto::v1::MetricRow>,
}

impl CurveJob {
    fn label(&self) -> String {
        match &self.agent {
            Some(agent) => format!("{} {agent}", self.id),
            None => self.id.clone(),
        }
    }

    /// `(x, y)` of the rows that have both, in x order.
    fn curve(&self, x: &str, y: &str) -> Vec<(f64, f64)> {
        let mut points: Vec<(f64, f64)> = self
            .rows
            .iter()
            .filter_map(|r| {
                let x = if x == "step" {
                    r.step as f64
                } else if x == ENV_STEPS {
                    *r.values.get(x)? * f64::from(self.action_repeat)
                } else {
                    *r.values.get(x)?
                };
                Some((x, *r.values.get(y)?))
            })
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        points
    }
}

/// `curve`'s y at `x` by linear interpolation (`x` within its x range; points in x order).
fn interpolate(curve: &[(f64, f64)], x: f64) -> f64 {
    let i = curve.partition_point(|p| p.0 < x);
    if i == 0 {
        return curve[0].1;
    }
    if i == curve.len() {
        return curve[i - 1].1;
    }
    let ((x0, y0), (x1, y1)) = (curve[i - 1], curve[i]);
    if x1 == x0 {
        return y1;
    }
    y0 + (y1 - y0) * (x - x0) / (x1 - x0)
}

/// The mean of `curves` on a common grid over the x range they all cover, with the min-max
/// band; `None` when their ranges do not overlap (or one is empty).
pub fn seed_band(curves: &[Vec<(f64, f64)>]) -> Option<(Vec<(f64, f64)>, Vec<(f64, f64, f64)>)> {
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for curve in curves {
        lo = lo.max(curve.first()?.0);
        hi = hi.min(curve.last()?.0);
    }
    if !(lo <= hi) {
        return None;
    }
    let n = if lo == hi { 1 } else { BAND_POINTS };
    let (mut mean, mut band) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for k in 0..n {
        let x = if n == 1 {
            lo
        } else {
            lo + (hi - lo) * k as f64 / (n - 1) as f64
        };
        let ys: Vec<f64> = curves.iter().map(|c| interpolate(c, x)).collect();
        let (min, max) = ys
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
                (a.min(*y), b.max(*y))
            });
        mean.push((x, ys.iter().sum::<f64>() / ys.len() as f64));
        band.push((x, min, max));
    }
    Some((mean, band))
}

/// One panel of a chart: a y quantity and its lines, and optionally a shaded x range.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub shade: Option<Shade>,
}

/// An x range drawn as a grey band behind the lines, with its legend label (the training
/// range of a zero-shot plot's task parameter).
#[derive(Clone, Debug, PartialEq)]
pub struct Shade {
    pub low: f64,
    pub high: f64,
    pub label: String,
}

impl Shade {
    /// The shade of a task's training range, `training range v_target in [1, 3]`.
    pub fn training_range(range: &crate::catalog::TrainRange) -> Shade {
        Shade {
            low: range.low,
            high: range.high,
            label: format!(
                "training range {} in [{}, {}]",
                range.param, range.low, range.high
            ),
        }
    }
}

/// The bytes of the font at `path`; a missing file names the Debian package.
fn read_font(path: &Path) -> Result<Vec<u8>, PlotError> {
    std::fs::read(path).map_err(|_| PlotError::FontMissing { path: path.into() })
}

/// Registers DejaVu Sans as plotters' `sans-serif` once per process (ab_glyph needs
/// `'static` bytes: the file is read and leaked once).
fn register_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let path = Path::new(FONT_PATH);
            let bytes = read_font(path).map_err(|e| e.to_string())?;
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).map_err(|_| {
                format!("the font {FONT_PATH} is not a TrueType font ab_glyph can read")
            })
        })
        .clone()
        .map_err(PlotError::Font)
}

/// `min..max` of `values` with 5% room; a single value gets ±1.
fn range(values: impl Iterator<Item = f64>) -> Option<std::ops::Range<f64>> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return None;
    }
    if lo == hi {
        return Some(lo - 1.0..hi + 1.0);
    }
    let room = (hi - lo) * 0.05;
    Some(lo - room..hi + room)
}

/// Draws `panels` stacked vertically into a PNG at `path`. Panels without a finite point
/// are left out; none at all is [`PlotError::NoData`].
pub fn draw_panels(path: &Path, title: &str, panels: &[Panel]) -> Result<(), PlotError> {
    register_font()?;
    let panels: Vec<&Panel> = panels
        .iter()
        .filter(|p| {
            p.series
                .iter()
                .flat_map(|s| &s.points)
                .any(|(x, y)| x.is_finite() && y.is_finite())
        })
        .collect();
    if panels.is_empty() {
        return Err(PlotError::NoData(format!(
            "{}: nothing to plot (no finite data points)",
            path.display()
        )));
    }
    let size = (SIZE.0, SIZE.1.max(360 * panels.len() as u32));
    render_grid(
        path,
        (title, 26),
        size,
        (panels.len(), 1),
        &panels,
        |area, panel| draw_panel(area, panel),
    )
}

/// Draws `panels` into a white `size` picture under `title` (text and size), one per cell
/// of a `(rows, columns)` grid in reading order, and writes it as a PNG at `path`.
fn render_grid<P>(
    path: &Path,
    title: (&str, u32),
    size: (u32, u32),
    grid: (usize, usize),
    panels: &[&P],
    draw: impl Fn(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>, &P) -> Result<(), String>,
) -> Result<(), PlotError> {
    let draw_error = |reason: String| PlotError::Draw {
        path: path.into(),
        reason,
    };
    let (width, height) = size;
    let mut pixels = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_error(e.to_string()))?;
        let root = root
            .titled(title.0, ("sans-serif", title.1))
            .map_err(|e| draw_error(e.to_string()))?;
        let areas = root.split_evenly(grid);
        for (area, panel) in areas.iter().zip(panels) {
            draw(area, panel).map_err(draw_error)?;
        }
        root.present().map_err(|e| draw_error(e.to_string()))?;
    }
    write_png(path, width, height, &pixels)
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
) -> Result<(), String> {
    let points = || {
        panel
            .series
            .iter()
            .flat_map(|s| {
                s.points
                    .iter()
                    .copied()
                    .chain(s.band.iter().flat_map(|(x, lo, hi)| [(*x, *lo), (*x, *hi)]))
            })
            .filter(|(x, y)| x.is_finite() && y.is_finite())
    };
    let shaded = panel.shade.iter().flat_map(|s| [s.low, s.high]);
    let x_range = range(points().map(|p| p.0).chain(shaded)).expect("the panel has a finite point");
    let y_range = range(points().map(|p| p.1)).expect("the panel has a finite point");
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(x_range, y_range.clone())
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(|e| e.to_string())?;
    if let Some(shade) = &panel.shade {
        let grey = RGBColor(150, 150, 150).mix(0.25);
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(shade.low, y_range.start), (shade.high, y_range.end)],
                grey.filled(),
            )))
            .map_err(|e| e.to_string())?
            .label(&shade.label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], grey.filled()));
    }
    for (index, series) in panel.series.iter().enumerate() {
        let color = Palette99::pick(index).to_rgba();
        if !series.band.is_empty() {
            let outline: Vec<(f64, f64)> = series
                .band
                .iter()
                .map(|(x, _, hi)| (*x, *hi))
                .chain(series.band.iter().rev().map(|(x, lo, _)| (*x, *lo)))
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline,
                    color.mix(0.2).filled(),
                )))
                .map_err(|e| e.to_string())?;
        }
        let finite: Vec<(f64, f64)> = series
            .points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        chart
            .draw_series(LineSeries::new(finite.clone(), color.stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label(&series.label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        chart
            .draw_series(PointSeries::of_element(
                finite,
                3,
                color.filled(),
                &|c, s, st| Circle::new(c, s, st),
            ))
            .map_err(|e| e.to_string())?;
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())
}

fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), PlotError> {
    let write_error = |reason: String| PlotError::Write {
        path: path.into(),
        reason,
    };
    let file = std::fs::File::create(path).map_err(|e| write_error(e.to_string()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder
        .write_header()
        .map_err(|e| write_error(e.to_string()))?;
    writer
        .write_image_data(rgb)
        .map_err(|e| write_error(e.to_string()))?;
    writer.finish().map_err(|e| write_error(e.to_string()))
}

/// Learning curves of `jobs`: `metric` (by default [`EPISODE_RETURN`]) against
/// [`ENV_STEPS`], the jobs of one agent as their mean with a min-max band when there are
/// several (drawn as lines when their env-step ranges do not overlap); then `model_loss` and
/// the first of [`RETURN_METRICS`] each job has, against the learner step.
pub fn learning_curves(path: &Path, jobs: &[CurveJob], metric: &str) -> Result<(), PlotError> {
    let mut groups: Vec<(String, Vec<&CurveJob>)> = Vec::new();
    for job in jobs {
        let key = job.agent.clone().unwrap_or_else(|| job.id.clone());
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, members)) => members.push(job),
            None => groups.push((key, vec![job])),
        }
    }
    let mut episodes = Vec::new();
    for (agent, members) in &groups {
        let curves: Vec<(&CurveJob, Vec<(f64, f64)>)> = members
            .iter()
            .map(|job| (*job, job.curve(ENV_STEPS, metric)))
            .filter(|(_, c)| !c.is_empty())
            .collect();
        let band = if curves.len() >= 2 {
            seed_band(&curves.iter().map(|(_, c)| c.clone()).collect::<Vec<_>>())
        } else {
            None
        };
        match band {
            Some((points, band)) => episodes.push(Series {
                label: format!(
                    "{agent}: mean of {} jobs ({}), band min-max",
                    curves.len(),
                    curves
                        .iter()
                        .map(|(j, _)| j.id.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                points,
                band,
            }),
            None => episodes.extend(curves.into_iter().map(|(job, points)| Series {
                label: job.label(),
                points,
                ..Default::default()
            })),
        }
    }
    let real = Panel {
        title: format!("{metric} of the actors' episodes (real, not imagined)"),
        x_label: "env steps (all actors)".into(),
        y_label: metric.into(),
        series: episodes,
        ..Default::default()
    };
    let loss = Panel {
        title: "world-model loss".into(),
        x_label: "learner step".into(),
        y_label: "model_loss".into(),
        series: jobs
            .iter()
            .map(|job| Series {
                label: job.label(),
                points: job.curve("step", "model_loss"),
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    };
    let imagined = Panel {
        title: "return (imagined, from the learner)".into(),
        x_label: "learner step".into(),
        y_label: "return".into(),
        series: jobs
            .iter()
            .filter_map(|job| {
                let metric = RETURN_METRICS
                    .iter()
                    .find(|m| job.rows.iter().any(|r| r.values.contains_key(**m)))?;
                Some(Series {
                    label: format!("{} ({metric})", job.label()),
                    points: job.curve("step", metric),
                    ..Default::default()
                })
            })
            .collect(),
        ..Default::default()
    };
    draw_panels(path, "learning curves", &[real, loss, imagined])
}

/// Return vs target speed: per job `(label, [(speed, mean return)])`, the task's training
/// range (`shade`) behind the lines.
pub fn return_vs_speed(
    path: &Path,
    x_label: &str,
    jobs: &[Series],
    shade: Option<Shade>,
) -> Result<(), PlotError> {
    draw_panels(
        path,
        "zero-shot return vs target speed",
        &[Panel {
            title: "mean episode return per suite entry".into(),
            x_label: x_label.into(),
            y_label: "return".into(),
            series: jobs.to_vec(),
            shade,
        }],
    )
}

/// One panel of `trajectories.png`: a maze (its wall boxes `[cx, cy, half_x, half_y]`), the
/// paths of its episodes (`[x, y]` points) and the targets they were given.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MazePanel {
    pub title: String,
    pub walls: Vec<[f32; 4]>,
    pub paths: Vec<Vec<(f64, f64)>>,
    pub targets: Vec<(f64, f64)>,
}

const MAZE_PANEL: u32 = 480;
const MAZE_COLUMNS: usize = 3;

/// Draws `panels` in a grid of square panels (at most [`MAZE_COLUMNS`] a row) into a PNG
/// at `path`; no panel with a finite path point is [`PlotError::NoData`].
pub fn trajectories(path: &Path, title: &str, panels: &[MazePanel]) -> Result<(), PlotError> {
    register_font()?;
    let panels: Vec<&MazePanel> = panels
        .iter()
        .filter(|p| {
            p.paths
                .iter()
                .flatten()
                .any(|(x, y)| x.is_finite() && y.is_finite())
        })
        .collect();
    if panels.is_empty() {
        return Err(PlotError::NoData(format!(
            "{}: nothing to plot (no episode path)",
            path.display()
        )));
    }
    let columns = panels.len().min(MAZE_COLUMNS);
    let rows = panels.len().div_ceil(MAZE_COLUMNS);
    let size = (MAZE_PANEL * columns as u32, MAZE_PANEL * rows as u32 + 40);
    render_grid(
        path,
        (title, 24),
        size,
        (rows, columns),
        &panels,
        |area, panel| draw_maze(area, panel),
    )
}

/// The square `x` and `y` ranges that hold every wall, path point and target, with room.
fn maze_extent(panel: &MazePanel) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let mut points: Vec<(f64, f64)> = panel.paths.iter().flatten().copied().collect();
    points.extend(&panel.targets);
    for [cx, cy, hx, hy] in &panel.walls {
        let (cx, cy, hx, hy) = (*cx as f64, *cy as f64, *hx as f64, *hy as f64);
        points.push((cx - hx, cy - hy));
        points.push((cx + hx, cy + hy));
    }
    let finite = || {
        points
            .iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
    };
    let x = range(finite().map(|p| p.0)).expect("the panel has a finite point");
    let y = range(finite().map(|p| p.1)).expect("the panel has a finite point");
    let half = (x.end - x.start).max(y.end - y.start) / 2.0;
    let (mx, my) = ((x.start + x.end) / 2.0, (y.start + y.end) / 2.0);
    (mx - half..mx + half, my - half..my + half)
}

fn draw_maze<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &MazePanel,
) -> Result<(), String> {
    let (x_range, y_range) = maze_extent(panel);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(x_range, y_range.clone())
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .disable_mesh()
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(|e| e.to_string())?;
    let wall = RGBColor(90, 90, 90);
    chart
        .draw_series(panel.walls.iter().map(|[cx, cy, hx, hy]| {
            let (cx, cy, hx, hy) = (*cx as f64, *cy as f64, *hx as f64, *hy as f64);
            Rectangle::new([(cx - hx, cy - hy), (cx + hx, cy + hy)], wall.filled())
        }))
        .map_err(|e| e.to_string())?;
    for (index, path) in panel.paths.iter().enumerate() {
        let color = Palette99::pick(index).to_rgba();
        let finite: Vec<(f64, f64)> = path
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        chart
            .draw_series(LineSeries::new(finite.clone(), color.stroke_width(2)))
            .map_err(|e| e.to_string())?;
        if let Some(start) = finite.first() {
            chart
                .draw_series(std::iter::once(Circle::new(*start, 5, BLACK.filled())))
                .map_err(|e| e.to_string())?;
        }
    }
    let target = RGBColor(0, 170, 0);
    chart
        .draw_series(
            panel
                .targets
                .iter()
                .map(|t| Circle::new(*t, 6, target.filled())),
        )
        .map_err(|e| e.to_string())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrl_proto::v1::MetricRow;

    fn rows(losses: &[f64]) -> Vec<MetricRow> {
        losses
            .iter()
            .enumerate()
            .map(|(i, loss)| MetricRow {
                step: 10 * (i as i64 + 1),
                values: [
                    ("model_loss".to_string(), *loss),
                    ("imag_return".to_string(), i as f64),
                ]
                .into(),
                ..Default::default()
            })
            .collect()
    }

    /// Width, height and colour type from the PNG's header, decoded with `png`.
    fn decode(path: &Path) -> (u32, u32, png::ColorType, Vec<u8>) {
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buffer = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buffer).unwrap();
        (info.width, info.height, info.color_type, buffer)
    }

    #[test]
    fn learning_curves_are_a_real_png_that_depends_on_the_data() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.png"), dir.path().join("b.png"));
        let job = |id: &str, agent: &str, losses: &[f64]| CurveJob {
            id: id.into(),
            agent: Some(agent.into()),
            action_repeat: 1,
            rows: rows(losses),
        };
        learning_curves(
            &a,
            &[job("job-1", "director", &[3.0, 2.0, 1.5])],
            EPISODE_RETURN,
        )
        .unwrap();
        learning_curves(
            &b,
            &[
                job("job-1", "director", &[3.0, 2.0, 1.5]),
                job("job-2", "dreamerv3", &[5.0, 1.0, 0.5, 0.2]),
            ],
            EPISODE_RETURN,
        )
        .unwrap();
        let (width, height, color, pixels) = decode(&a);
        assert_eq!((width, height, color), (1000, 720, png::ColorType::Rgb));
        // Not a blank canvas: lines and text put many non-white pixels on it.
        let dark = pixels
            .chunks(3)
            .filter(|p| p.iter().all(|c| *c < 128))
            .count();
        assert!(dark > 2000, "{dark} dark pixels");
        assert_ne!(decode(&b).3, pixels, "different data drew the same picture");
    }

    #[test]
    fn curves_against_env_steps_count_the_action_repeat_and_the_step_axis_does_not() {
        let job = CurveJob {
            id: "job-1".into(),
            agent: Some("dreamerv3".into()),
            action_repeat: 2,
            rows: (1..=3)
                .map(|k| MetricRow {
                    step: 10 * k,
                    values: [
                        ("env_steps".to_string(), 100.0 * k as f64),
                        ("episode_return".to_string(), -(k as f64)),
                    ]
                    .into(),
                    ..Default::default()
                })
                .collect(),
        };
        assert_eq!(
            job.curve(ENV_STEPS, EPISODE_RETURN),
            [(200.0, -1.0), (400.0, -2.0), (600.0, -3.0)],
            "the actors count agent steps; DreamerV3 repeats each action twice"
        );
        assert_eq!(
            job.curve("step", EPISODE_RETURN),
            [(10.0, -1.0), (20.0, -2.0), (30.0, -3.0)]
        );
    }

    #[test]
    fn a_seed_band_is_the_mean_and_min_max_over_the_common_range() {
        let a = vec![(0.0, 0.0), (10.0, 10.0), (20.0, 20.0)];
        let b = vec![(5.0, 5.0), (15.0, -5.0)];
        let (mean, band) = seed_band(&[a.clone(), b.clone()]).unwrap();
        assert_eq!(mean.len(), BAND_POINTS);
        assert_eq!((mean[0].0, mean.last().unwrap().0), (5.0, 15.0));
        // At x = 5: a is 5, b is 5. At x = 15: a is 15, b is -5.
        assert_eq!(mean[0].1, 5.0);
        assert_eq!(mean.last().unwrap().1, 5.0);
        assert_eq!(*band.last().unwrap(), (15.0, -5.0, 15.0));
        for ((x, m), (bx, lo, hi)) in mean.iter().zip(&band) {
            assert_eq!(x, bx);
            assert!(lo <= m && m <= hi, "{lo} {m} {hi}");
        }
        assert!(seed_band(&[a.clone(), vec![(30.0, 1.0), (40.0, 2.0)]]).is_none());
        assert!(seed_band(&[a, vec![]]).is_none());
    }

    #[test]
    fn learning_curves_draw_the_episode_return_band_of_several_seeds() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("seeds.png");
        let seed = |id: &str, slope: f64| CurveJob {
            id: id.into(),
            agent: Some("dreamerv3".into()),
            action_repeat: 2,
            rows: (1..=8)
                .map(|k| MetricRow {
                    step: 10 * k,
                    values: [
                        ("model_loss".to_string(), 1.0 / k as f64),
                        ("env_steps".to_string(), 100.0 * k as f64),
                        ("episode_return".to_string(), slope * k as f64),
                    ]
                    .into(),
                    ..Default::default()
                })
                .collect(),
        };
        let seeds = [seed("job-1", 1.0), seed("job-2", 2.0), seed("job-3", 4.0)];
        learning_curves(&path, &seeds, EPISODE_RETURN).unwrap();
        let (width, height, _, pixels) = decode(&path);
        // Two panels (the rows have no imagined return), the first with the band.
        assert_eq!((width, height), (1000, 720));
        // The band is the line's colour mixed 20% onto white: a light shade of Palette99's
        // first colour fills many pixels.
        let first = Palette99::pick(0).to_rgba();
        let light = |c: u8| (255.0 - 0.2 * (255.0 - f64::from(c))).round() as i32;
        let shade = [light(first.0), light(first.1), light(first.2)];
        let count_shaded = |rgb: &[u8]| {
            rgb.chunks(3)
                .filter(|p| {
                    p.iter()
                        .zip(&shade)
                        .all(|(c, s)| (i32::from(*c) - s).abs() <= 2)
                })
                .count()
        };
        let shaded = count_shaded(&pixels);
        assert!(shaded > 5000, "{shaded} band pixels");
        let single = dir.path().join("single.png");
        learning_curves(&single, &seeds[..1], EPISODE_RETURN).unwrap();
        let (_, _, _, one) = decode(&single);
        let shaded_one = count_shaded(&one);
        assert!(
            shaded_one < shaded / 10,
            "one seed drew a band: {shaded_one}"
        );
    }

    #[test]
    fn a_missing_font_names_its_path_and_the_debian_package() {
        let e = read_font(Path::new("/no/such/DejaVuSans.ttf")).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("/no/such/DejaVuSans.ttf"), "{text}");
        assert!(text.contains("fonts-dejavu-core"), "{text}");
        assert!(read_font(Path::new(FONT_PATH)).unwrap().len() > 100_000);
    }

    #[test]
    fn return_vs_speed_draws_one_line_per_job_and_empty_data_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.png");
        let series = |label: &str, slope: f64| Series {
            label: label.into(),
            points: (0..9)
                .map(|v| (v as f64, 100.0 - slope * v as f64))
                .collect(),
            ..Default::default()
        };
        return_vs_speed(
            &path,
            "v_target",
            &[
                series("job-3 director", 5.0),
                series("job-4 dreamerv3", 9.0),
            ],
            None,
        )
        .unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        assert!(bytes.len() > 10_000, "{} bytes", bytes.len());
        let (width, height, _, _) = decode(&path);
        assert_eq!((width, height), (1000, 700));
        let e = return_vs_speed(
            &path,
            "v_target",
            &[Series {
                label: "x".into(),
                points: vec![(1.0, f64::NAN)],
                ..Default::default()
            }],
            None,
        )
        .unwrap_err();
        assert!(matches!(e, PlotError::NoData(_)), "{e}");
    }

    #[test]
    fn the_training_range_is_shaded_behind_a_zero_shot_speed_curve() {
        let dir = tempfile::tempdir().unwrap();
        let line = [Series {
            label: "director".into(),
            points: (0..9)
                .map(|v| (v as f64, 900.0 - 90.0 * v as f64))
                .collect(),
            ..Default::default()
        }];
        let walker = crate::catalog::task("walker_speed").unwrap();
        let shade = Shade::training_range(walker.train_range.as_ref().unwrap());
        assert_eq!(shade.label, "training range v_target in [1, 3]");
        let (plain, shaded) = (dir.path().join("plain.png"), dir.path().join("shaded.png"));
        return_vs_speed(&plain, "v_target", &line, None).unwrap();
        return_vs_speed(&shaded, "v_target", &line, Some(shade)).unwrap();
        // Grey 150 at 25% on white is 229: a band 2 of the 8 x units wide fills many pixels.
        let grey = |path: &Path| {
            decode(path)
                .3
                .chunks(3)
                .filter(|p| p.iter().all(|c| (i32::from(*c) - 229).abs() <= 2))
                .count()
        };
        let (without, with) = (grey(&plain), grey(&shaded));
        assert!(with > without + 50_000, "{without} -> {with} grey pixels");
    }

    #[test]
    fn trajectories_draw_walls_paths_and_targets_in_square_panels() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.png");
        // A 10 x 10 box with one wall across the middle, and a path around it.
        let walls = vec![
            [0.0, 5.0, 5.0, 0.25],
            [0.0, -5.0, 5.0, 0.25],
            [5.0, 0.0, 0.25, 5.0],
            [-5.0, 0.0, 0.25, 5.0],
            [-1.0, 0.0, 4.0, 0.25],
        ];
        let panel = |paths: Vec<Vec<(f64, f64)>>| MazePanel {
            title: "job-5 ant_umaze".into(),
            walls: walls.clone(),
            paths,
            targets: vec![(-3.0, 3.0)],
        };
        let around = vec![(-3.0, -3.0), (4.0, -3.0), (4.0, 3.0), (-3.0, 3.0)];
        trajectories(
            &path,
            "zero-shot trajectories",
            &[panel(vec![around.clone()])],
        )
        .unwrap();
        let (width, height, _, one) = decode(&path);
        assert_eq!((width, height), (MAZE_PANEL, MAZE_PANEL + 40));
        // Wall grey and target green are both in the picture.
        let has = |rgb: &[u8], colour: [u8; 3]| rgb.chunks(3).any(|p| p == colour);
        assert!(has(&one, [90, 90, 90]) && has(&one, [0, 170, 0]));

        let other = vec![(-3.0, -3.0), (-4.0, 3.0)];
        let four: Vec<MazePanel> = (0..4)
            .map(|_| panel(vec![around.clone(), other.clone()]))
            .collect();
        trajectories(&path, "zero-shot trajectories", &four).unwrap();
        let (width, height, _, _) = decode(&path);
        assert_eq!((width, height), (3 * MAZE_PANEL, 2 * MAZE_PANEL + 40));

        trajectories(&path, "t", &[panel(vec![other])]).unwrap();
        let (_, _, _, moved) = decode(&path);
        assert_ne!(one, moved, "the picture depends on the path");
        let e = trajectories(&path, "t", &[panel(vec![vec![(f64::NAN, 0.0)]])]).unwrap_err();
        assert!(matches!(e, PlotError::NoData(_)), "{e}");
    }
}
