//! PNG plots with an embedded font (DejaVu Sans, see assets/DejaVuSans-LICENSE.txt), so
//! they render the same on a machine without system fonts.

use anyhow::{Result, anyhow};
use condex_dataset::{DatasetStats, Split};
use plotters::prelude::*;
use std::path::Path;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

fn err<E: std::fmt::Display>(path: &Path) -> impl FnOnce(E) -> anyhow::Error + '_ {
    move |e| anyhow!("drawing {}: {e}", path.display())
}

const BINS: usize = 10;

/// Left: for each category, the share of its objects per positive-rate bin (the paper's
/// statistics figure). Right: positive rate of the objects and of their homogeneous twins,
/// and the share of labels that flip.
pub fn dataset_stats(stats: &DatasetStats, path: &Path) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (1400, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(err(path))?;
    let (left, right) = root.split_horizontally(900);
    let mut chart = ChartBuilder::on(&left)
        .caption(format!("{}: per-object positive rate of 30 random grasps", stats.dataset), ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0f64..1.0, 0.0f64..0.6)
        .map_err(err(path))?;
    chart
        .configure_mesh()
        .x_desc("positive rate of the object's trials")
        .y_desc("share of the category's objects")
        .draw()
        .map_err(err(path))?;
    for (k, c) in stats.categories.iter().enumerate() {
        let mut bins = [0usize; BINS];
        for &r in &c.object_positive_rates {
            bins[((r * BINS as f64) as usize).min(BINS - 1)] += 1;
        }
        let n = c.object_positive_rates.len().max(1) as f64;
        let color = Palette99::pick(k).to_rgba();
        let style = if c.split == Split::Cc { color.stroke_width(3) } else { color.stroke_width(2) };
        let points: Vec<(f64, f64)> = bins.iter().enumerate().map(|(i, &b)| ((i as f64 + 0.5) / BINS as f64, b as f64 / n)).collect();
        chart
            .draw_series(LineSeries::new(points, style))
            .map_err(err(path))?
            .label(format!("{}{} ({:.2})", c.category, if c.split == Split::Cc { " [CC]" } else { "" }, c.positive_rate))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(err(path))?;

    let bars = [
        ("positive rate", stats.positive_rate),
        ("homogeneous twins", stats.homogeneous_positive_rate),
        ("labels flipped", stats.sensitivity_flip_rate),
    ];
    let mut chart = ChartBuilder::on(&right)
        .caption("physics sensitivity", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(45)
        .build_cartesian_2d((0..bars.len() - 1).into_segmented(), 0.0f64..1.0)
        .map_err(err(path))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_label_formatter(&|x| match x {
            SegmentValue::CenterOf(i) | SegmentValue::Exact(i) => bars.get(*i).map(|b| b.0.to_string()).unwrap_or_default(),
            SegmentValue::Last => String::new(),
        })
        .y_desc("fraction of trials")
        .draw()
        .map_err(err(path))?;
    chart
        .draw_series(bars.iter().enumerate().map(|(i, (_, v))| {
            let color = if i == 2 { RED.mix(0.7) } else { BLUE.mix(0.6) };
            Rectangle::new([(SegmentValue::Exact(i), 0.0), (SegmentValue::Exact(i + 1), *v)], color.filled())
        }))
        .map_err(err(path))?;
    chart
        .draw_series(
            bars.iter()
                .enumerate()
                .map(|(i, (_, v))| Text::new(format!("{v:.3}"), (SegmentValue::CenterOf(i), v + 0.03), ("sans-serif", 16))),
        )
        .map_err(err(path))?;
    root.present().map_err(err(path))?;
    Ok(())
}

/// The depth image of object `index` of an object set as collection sees it, with the
/// executed grasps drawn as jaw lines: green succeeded, red failed.
pub fn object_grasps(objects_dir: &Path, index: usize, seed: u64, path: &Path) -> Result<()> {
    use condex_sim::collect::Collector;
    register_font();
    let set = condex_sim::objects::ObjectSet::load(objects_dir)?;
    let (object, _) = set.objects.get(index).ok_or_else(|| anyhow!("object set {} has no object {index}", objects_dir.display()))?;
    let object = Collector::seeded(object, seed);
    let config = condex_sim::SimConfig::default();
    let intrinsics = condex_camera::CameraIntrinsics::realsense_640x480();
    let trials = Collector::new(&config, intrinsics).collect(&object)?;
    let (w, h) = (trials.depth.width, trials.depth.height);
    let root = BitMapBackend::new(path, (w, h + 30)).into_drawing_area();
    root.fill(&WHITE).map_err(err(path))?;
    let (lo, hi) = trials.depth.valid_range().unwrap_or((0.0, 1.0));
    for v in 0..h {
        for u in 0..w {
            let d = trials.depth.depth_m[(v * w + u) as usize];
            let g = if d > 0.0 { (255.0 * (1.0 - (d - lo) / (hi - lo).max(1e-6))) as u8 } else { 0 };
            root.draw_pixel((u as i32, v as i32 + 30), &RGBColor(g, g, g)).map_err(err(path))?;
        }
    }
    for t in &trials.trials {
        let (s, c) = t.grasp.angle_rad.sin_cos();
        let half_px = t.grasp.width_m / 2.0 * intrinsics.fx / t.grasp.depth_m;
        let [x, y] = t.grasp.center_px;
        let color = if t.outcome.success() { GREEN } else { RED };
        let p = |k: f64| ((x + k * c * half_px) as i32, (y + k * s * half_px) as i32 + 30);
        root.draw(&PathElement::new(vec![p(-1.0), p(1.0)], color.stroke_width(2))).map_err(err(path))?;
        root.draw(&Circle::new(p(0.0), 2, color.filled())).map_err(err(path))?;
    }
    let positives = trials.trials.iter().filter(|t| t.outcome.success()).count();
    root.draw(&Text::new(
        format!("{}: {} of {} grasps held (green)", object.name, positives, trials.trials.len()),
        (8, 6),
        ("sans-serif", 18),
    ))
    .map_err(err(path))?;
    root.present().map_err(err(path))?;
    Ok(())
}

/// Error rate against the number of context trials, one line per method; context-free
/// methods (DexNet) dashed, as the paper draws them.
pub fn error_vs_context(title: &str, curves: &[(String, bool, Vec<f64>)], path: &Path) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(err(path))?;
    let k_max = curves.iter().map(|c| c.2.len()).max().unwrap_or(1).saturating_sub(1).max(1);
    let y_max = curves.iter().flat_map(|c| c.2.iter().copied()).filter(|v| v.is_finite()).fold(0.0f64, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(42)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0f64..k_max as f64, 0.0f64..(y_max * 1.15).max(0.05))
        .map_err(err(path))?;
    chart.configure_mesh().x_desc("context trials").y_desc("error rate (FP + FN) / (P + N)").draw().map_err(err(path))?;
    for (i, (name, flat, curve)) in curves.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let points: Vec<(f64, f64)> = curve.iter().enumerate().filter(|(_, v)| v.is_finite()).map(|(k, &v)| (k as f64, v)).collect();
        let series = if *flat {
            let mut dashed = Vec::new();
            for w in points.windows(2) {
                let (a, b) = (w[0], w[1]);
                dashed.push(PathElement::new(vec![a, ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0)], color.stroke_width(2)));
            }
            chart.draw_series(dashed).map_err(err(path))?
        } else {
            chart.draw_series(LineSeries::new(points.clone(), color.stroke_width(3))).map_err(err(path))?
        };
        series.label(name.clone()).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(3)));
        if !*flat {
            chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, color.filled()))).map_err(err(path))?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(err(path))?;
    root.present().map_err(err(path))?;
    Ok(())
}

/// Grouped bars: for each group (a category, then "all"), one bar per policy. A policy named
/// `random` is drawn as a dashed line across each group instead (the paper's figures).
pub fn grasp_accuracy(title: &str, groups: &[String], policies: &[(String, Vec<f64>)], path: &Path) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (1100, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(err(path))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(20)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0f64..groups.len() as f64, 0.0f64..1.5)
        .map_err(err(path))?;
    chart.configure_mesh().disable_x_mesh().disable_x_axis().y_desc("grasp accuracy").draw().map_err(err(path))?;
    let bars: Vec<&(String, Vec<f64>)> = policies.iter().filter(|p| p.0 != "random").collect();
    let width = 0.8 / bars.len().max(1) as f64;
    for (i, (name, values)) in bars.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        chart
            .draw_series(values.iter().enumerate().map(|(g, &v)| {
                let x0 = g as f64 + 0.1 + i as f64 * width;
                Rectangle::new([(x0, 0.0), (x0 + width * 0.92, v)], color.filled())
            }))
            .map_err(err(path))?
            .label(name.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], color.filled()));
    }
    if let Some((_, values)) = policies.iter().find(|p| p.0 == "random") {
        let mut dashes = Vec::new();
        for (g, &v) in values.iter().enumerate() {
            let mut x = g as f64 + 0.05;
            while x < g as f64 + 0.95 {
                dashes.push(PathElement::new(vec![(x, v), ((x + 0.03).min(g as f64 + 0.95), v)], BLACK.stroke_width(2)));
                x += 0.06;
            }
        }
        chart
            .draw_series(dashes)
            .map_err(err(path))?
            .label("random")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 14, y)], BLACK.stroke_width(2)));
    }
    chart
        .draw_series(
            groups.iter().enumerate().map(|(g, name)| Text::new(name.clone(), (g as f64 + 0.4, 1.03), ("sans-serif", 16).into_font())),
        )
        .map_err(err(path))?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(err(path))?;
    root.present().map_err(err(path))?;
    Ok(())
}

/// One process's samples in time order: (t_s, rss_kib, fds).
pub type ResourceSamples = Vec<(f64, u64, u64)>;

/// A long run's node resources: resident memory (top) and open descriptors (bottom) against
/// minutes, one color a node and one line a process (a restart starts a new one). `series`:
/// (node, its samples) per process.
pub fn node_resources(title: &str, series: &[(String, ResourceSamples)], path: &Path) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (1000, 760)).into_drawing_area();
    root.fill(&WHITE).map_err(err(path))?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(err(path))?;
    let (top, bottom) = root.split_vertically(380);
    let t_max = series.iter().flat_map(|s| s.1.iter().map(|p| p.0 / 60.0)).fold(1.0f64, f64::max);
    let nodes: Vec<&str> = {
        let mut n: Vec<&str> = series.iter().map(|s| s.0.as_str()).collect();
        n.sort();
        n.dedup();
        n
    };
    type Pick = fn(&(f64, u64, u64)) -> f64;
    let memory: Pick = |p| p.1 as f64 / 1024.0;
    let descriptors: Pick = |p| p.2 as f64;
    for (area, y_desc, y) in [(&top, "resident memory (MiB)", memory), (&bottom, "open descriptors", descriptors)] {
        let y_max = series.iter().flat_map(|s| s.1.iter().map(y)).fold(1.0f64, f64::max);
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0f64..t_max, 0.0f64..y_max * 1.15)
            .map_err(err(path))?;
        chart.configure_mesh().x_desc("minutes since the start").y_desc(y_desc).draw().map_err(err(path))?;
        let mut labeled = std::collections::BTreeSet::new();
        for (node, points) in series {
            let color = Palette99::pick(nodes.iter().position(|n| n == node).unwrap_or(0)).to_rgba();
            let line = LineSeries::new(points.iter().map(|p| (p.0 / 60.0, y(p))), color.stroke_width(2));
            let drawn = chart.draw_series(line).map_err(err(path))?;
            if labeled.insert(node.clone()) {
                drawn.label(node.clone()).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(3)));
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(err(path))?;
    }
    root.present().map_err(err(path))?;
    Ok(())
}
