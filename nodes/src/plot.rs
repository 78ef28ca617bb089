//! Plain SVG figures for the report: per-method bars, the stratified plot (paper Fig. 4a), and
//! world-space wrist trajectories (GT vs the methods). No plotting dependency: each figure is a
//! few dozen SVG elements, written with a PNG rendering beside it for viewers that show no SVG.

use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::Path;
use std::sync::LazyLock;

/// The system's fonts, with the first common sans-serif face as `sans-serif` (fontdb's own
/// default, Arial, is absent from most Linux machines); `None` when no font is installed.
static FONTS: LazyLock<Option<resvg::usvg::FontdbResolver>> = LazyLock::new(|| {
    let mut db = resvg::usvg::fontdb::Database::new();
    db.load_system_fonts();
    let has = |name: &str| {
        db.faces()
            .any(|f| f.families.iter().any(|(n, _)| n == name))
    };
    let sans = [
        "DejaVu Sans",
        "Liberation Sans",
        "Noto Sans",
        "Arial",
        "Helvetica",
    ]
    .into_iter()
    .find(|f| has(f))
    .or_else(|| {
        db.faces()
            .next()
            .and_then(|f| f.families.first())
            .map(|(n, _)| n.as_str())
    })?
    .to_string();
    db.set_sans_serif_family(sans);
    Some(resvg::usvg::FontdbResolver::new(move || db))
});

/// Write `NAME.svg` and its PNG rendering `NAME.png` (at twice the size) into `dir`, each
/// atomically. With no font on the machine the PNG would have no text: it is left out, with a
/// warning, and the SVG is still written.
pub fn write_figure(dir: &Path, name: &str, svg: &str) -> Result<()> {
    stablehand_data::write_atomic(&dir.join(format!("{name}.svg")), svg.as_bytes())?;
    let Some(fonts) = FONTS.as_ref() else {
        eprintln!("warning: no font installed: {name}.png not written ({name}.svg is)");
        return Ok(());
    };
    let png = render_png(svg, fonts).with_context(|| format!("rendering {name}.svg"))?;
    Ok(stablehand_data::write_atomic(
        &dir.join(format!("{name}.png")),
        &png,
    )?)
}

fn render_png(svg: &str, fonts: &resvg::usvg::FontdbResolver) -> Result<Vec<u8>> {
    use resvg::{tiny_skia, usvg};
    let resolvers = usvg::Resolvers {
        font: fonts,
        ..Default::default()
    };
    let tree = usvg::Tree::from_str(svg, &usvg::Options::default(), &resolvers)?;
    let size = tree
        .size()
        .to_int_size()
        .scale_by(2.0)
        .context("empty figure")?;
    let mut pixmap =
        tiny_skia::Pixmap::new(size.width(), size.height()).context("figure too large")?;
    resvg::render(
        &tree,
        tiny_skia::Transform::from_scale(2.0, 2.0),
        &mut pixmap.as_mut(),
    );
    Ok(pixmap.encode_png()?)
}

/// The plot area: `PAD` from the left, top and bottom, `PLOT_W` wide; the legend sits to its
/// right, below the title, and the figure is as wide as the longest legend entry needs.
const PLOT_W: f64 = 404.0;
const H: f64 = 360.0;
const PAD: f64 = 56.0;
/// The first legend row's baseline: clear of the 13 px title at y = 18.
const LEGEND_TOP: f64 = 44.0;
/// An 11 px sans-serif character's advance, generously (DejaVu Sans averages ≈ 6.3 px).
const CHAR_W: f64 = 6.8;
const COLORS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
];

/// The figure's width: the plot area, then the legend's swatch and its longest entry.
fn width(names: &[String]) -> f64 {
    let longest = names.iter().map(|n| n.chars().count()).max().unwrap_or(0);
    (PAD + PLOT_W + 36.0 + CHAR_W * longest as f64).max(PAD + PLOT_W + PAD)
}

fn header(title: &str, w: f64) -> String {
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w:.0}\" height=\"{H}\" viewBox=\"0 0 {w:.0} {H}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n<text x=\"{:.0}\" y=\"18\" text-anchor=\"middle\" font-size=\"13\">{}</text>\n",
        w / 2.0,
        escape(title)
    )
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn legend(s: &mut String, names: &[String]) {
    let x = PAD + PLOT_W + 16.0;
    for (i, n) in names.iter().enumerate() {
        let y = LEGEND_TOP + 14.0 * i as f64;
        let _ = writeln!(
            s,
            "<rect x=\"{x}\" y=\"{}\" width=\"10\" height=\"10\" fill=\"{}\"/><text x=\"{}\" y=\"{y}\">{}</text>",
            y - 9.0,
            COLORS[i % COLORS.len()],
            x + 15.0,
            escape(n)
        );
    }
}

/// Round y ticks from 0 past `max`: a step of 1, 2, 2.5 or 5 × 10^k giving 3 to 6 intervals.
/// Returns the step and the axis top (a whole number of steps, ≥ `max`).
pub fn nice_ticks(max: f64) -> (f64, f64) {
    let max = if max.is_finite() && max > 0.0 {
        max
    } else {
        1.0
    };
    let mag = 10f64.powf((max / 6.0).log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|step| (max / step).ceil() <= 6.0)
        .unwrap_or(10.0 * mag);
    (step, step * (max / step).ceil().max(1.0))
}

/// The y axis from 0 to `top` in steps of `step`, with its grid lines and label.
fn y_axis(s: &mut String, (step, top): (f64, f64), label: &str) {
    let decimals = if step.fract().abs() > 1e-9 { 1 } else { 0 };
    let intervals = (top / step).round() as usize;
    for k in 0..=intervals {
        let v = step * k as f64;
        let y = H - PAD - (H - 2.0 * PAD) * v / top;
        let _ = writeln!(
            s,
            "<line x1=\"{PAD}\" y1=\"{y:.1}\" x2=\"{}\" y2=\"{y:.1}\" stroke=\"#ddd\"/><text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{v:.decimals$}</text>",
            PAD + PLOT_W,
            PAD - 4.0,
            y + 4.0
        );
    }
    let _ = writeln!(
        s,
        "<text x=\"14\" y=\"{}\" transform=\"rotate(-90 14 {})\" text-anchor=\"middle\">{}</text>",
        H / 2.0,
        H / 2.0,
        escape(label)
    );
}

/// The y axis's ticks for every value of `methods` (a 5 % headroom above the largest).
fn y_ticks(methods: &[(String, Vec<Option<f64>>)]) -> (f64, f64) {
    let max = methods
        .iter()
        .flat_map(|(_, v)| v.iter().flatten())
        .fold(0.0f64, |a, b| a.max(*b));
    nice_ticks(max * 1.05)
}

fn names<T>(series: &[(String, T)]) -> Vec<String> {
    series.iter().map(|(n, _)| n.clone()).collect()
}

/// Grouped bars: one group per metric in `metrics`, one bar per method.
pub fn bars(title: &str, metrics: &[&str], methods: &[(String, Vec<Option<f64>>)]) -> String {
    let mut s = header(title, width(&names(methods)));
    let ticks = y_ticks(methods);
    let max = ticks.1;
    y_axis(&mut s, ticks, "mm");
    let group = PLOT_W / metrics.len() as f64;
    let bar = group * 0.8 / methods.len().max(1) as f64;
    for (g, m) in metrics.iter().enumerate() {
        let x0 = PAD + group * g as f64 + group * 0.1;
        for (i, (_, v)) in methods.iter().enumerate() {
            if let Some(v) = v[g] {
                let h = (H - 2.0 * PAD) * v / max;
                let _ = writeln!(
                    s,
                    "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{h:.1}\" fill=\"{}\"><title>{v:.1}</title></rect>",
                    x0 + bar * i as f64,
                    H - PAD - h,
                    bar * 0.9,
                    COLORS[i % COLORS.len()]
                );
            }
        }
        let _ = writeln!(
            s,
            "<text x=\"{:.1}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
            x0 + group * 0.4,
            H - PAD + 16.0,
            escape(m)
        );
    }
    legend(&mut s, &names(methods));
    s.push_str("</svg>\n");
    s
}

/// Lines over categories: one polyline per method (missing points skipped).
pub fn lines(
    title: &str,
    xs: &[String],
    methods: &[(String, Vec<Option<f64>>)],
    y_label: &str,
) -> String {
    let mut s = header(title, width(&names(methods)));
    let ticks = y_ticks(methods);
    let max = ticks.1;
    y_axis(&mut s, ticks, y_label);
    let step = (PLOT_W - 20.0) / (xs.len().max(2) - 1) as f64;
    let x = |i: usize| PAD + 10.0 + step * i as f64;
    for (i, label) in xs.iter().enumerate() {
        let _ = writeln!(
            s,
            "<text x=\"{:.1}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
            x(i),
            H - PAD + 16.0,
            escape(label)
        );
    }
    for (k, (_, v)) in methods.iter().enumerate() {
        let pts: Vec<String> = v
            .iter()
            .enumerate()
            .filter_map(|(i, p)| {
                p.map(|p| format!("{:.1},{:.1}", x(i), H - PAD - (H - 2.0 * PAD) * p / max))
            })
            .collect();
        let _ = writeln!(
            s,
            "<polyline points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"2\"/>",
            pts.join(" "),
            COLORS[k % COLORS.len()]
        );
    }
    legend(&mut s, &names(methods));
    s.push_str("</svg>\n");
    s
}

/// Top-down (x, y) paths in metres, one per series, on equal axes.
pub fn paths(title: &str, series: &[(String, Vec<[f64; 2]>)]) -> String {
    let mut s = header(title, width(&names(series)));
    let all: Vec<[f64; 2]> = series.iter().flat_map(|(_, p)| p.iter().copied()).collect();
    if all.is_empty() {
        s.push_str("</svg>\n");
        return s;
    }
    let (lo, hi) = all
        .iter()
        .fold(([f64::MAX; 2], [f64::MIN; 2]), |(lo, hi), p| {
            (
                [lo[0].min(p[0]), lo[1].min(p[1])],
                [hi[0].max(p[0]), hi[1].max(p[1])],
            )
        });
    // Equal axes: the longer extent fills the plot's height, and both are centred in the plot.
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-3);
    let size = H - 2.0 * PAD;
    let left = PAD + (PLOT_W - (hi[0] - lo[0]) / span * size) / 2.0;
    let bottom = H - PAD - (size - (hi[1] - lo[1]) / span * size) / 2.0;
    let map = |p: [f64; 2]| {
        (
            left + (p[0] - lo[0]) / span * size,
            bottom - (p[1] - lo[1]) / span * size,
        )
    };
    for (k, (_, p)) in series.iter().enumerate() {
        let pts: Vec<String> = p
            .iter()
            .map(|q| {
                let (x, y) = map(*q);
                format!("{x:.1},{y:.1}")
            })
            .collect();
        let _ = writeln!(
            s,
            "<polyline points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"1.5\"/>",
            pts.join(" "),
            COLORS[k % COLORS.len()]
        );
    }
    let _ = writeln!(
        s,
        "<text x=\"{PAD}\" y=\"{}\">{:.2} m across</text>",
        H - 12.0,
        span
    );
    legend(&mut s, &names(series));
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_largest_value() {
        // (largest value, step, top): worked by hand from the 1–2–2.5–5 rule.
        for (max, step, top) in [
            (118.0, 20.0, 120.0),
            (1020.0, 200.0, 1200.0),
            (5.35, 1.0, 6.0),
            (42.0, 10.0, 50.0),
            (0.7, 0.2, 0.8),
            (0.0, 0.2, 1.0),
        ] {
            let (s, t) = nice_ticks(max);
            assert!(
                (s - step).abs() < 1e-9 && (t - top).abs() < 1e-9,
                "{max}: {s} {t}"
            );
        }
    }

    /// The `x` and text of every `<text>` element of `svg`.
    fn texts(svg: &str) -> Vec<(f64, f64, String)> {
        svg.split("<text ")
            .skip(1)
            .map(|t| {
                let attr = |k: &str| {
                    let v = t.split(&format!("{k}=\"")).nth(1).unwrap();
                    v[..v.find('"').unwrap()].parse::<f64>().unwrap()
                };
                let body = &t[t.find('>').unwrap() + 1..t.find("</text>").unwrap()];
                (attr("x"), attr("y"), body.to_string())
            })
            .collect()
    }

    #[test]
    fn the_legend_fits_the_figure_below_the_title_and_right_of_the_plot() {
        let long = "slam_projection_interp_translation".to_string();
        let methods = vec![
            ("stablehand".to_string(), vec![Some(29.4), Some(3.1)]),
            (long.clone(), vec![Some(118.0), None]),
        ];
        let svg = bars(
            "A title as long as the figure's, or longer",
            &["W", "PA"],
            &methods,
        );
        let w: f64 = {
            let v = svg.split("width=\"").nth(1).unwrap();
            v[..v.find('"').unwrap()].parse().unwrap()
        };
        let t = texts(&svg);
        let entry = t.iter().find(|(_, _, s)| *s == long).unwrap();
        assert!(
            entry.0 + CHAR_W * long.len() as f64 <= w,
            "{entry:?} in {w}"
        );
        assert!(entry.0 > PAD + PLOT_W, "the legend overlaps the plot");
        let first = t.iter().find(|(_, _, s)| s == "stablehand").unwrap();
        assert!(first.1 - 11.0 > 18.0, "the legend overlaps the title");
        // 118 mm with 5 % headroom is 123.9: the y axis reads 0, 25, …, 125.
        let ticks: Vec<&str> = t
            .iter()
            .filter(|(x, _, _)| *x == PAD - 4.0)
            .map(|(_, _, s)| s.as_str())
            .collect();
        assert_eq!(ticks, ["0", "25", "50", "75", "100", "125"]);
    }
}
