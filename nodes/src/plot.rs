//! Plain SVG figures for the report: per-method bars, the stratified plot (paper Fig. 4a), and
//! world-space wrist trajectories (GT vs the methods). No plotting dependency: each figure is a
//! few dozen SVG elements.

use std::fmt::Write as _;

const W: f64 = 640.0;
const H: f64 = 360.0;
const PAD: f64 = 56.0;
const COLORS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
];

fn header(title: &str) -> String {
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" viewBox=\"0 0 {W} {H}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n<text x=\"{}\" y=\"18\" text-anchor=\"middle\" font-size=\"13\">{}</text>\n",
        W / 2.0,
        escape(title)
    )
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn legend(s: &mut String, names: &[String]) {
    for (i, n) in names.iter().enumerate() {
        let y = 30.0 + 14.0 * i as f64;
        let _ = writeln!(
            s,
            "<rect x=\"{}\" y=\"{}\" width=\"10\" height=\"10\" fill=\"{}\"/><text x=\"{}\" y=\"{}\">{}</text>",
            W - 170.0,
            y - 9.0,
            COLORS[i % COLORS.len()],
            W - 155.0,
            y,
            escape(n)
        );
    }
}

fn y_axis(s: &mut String, max: f64, label: &str) {
    for k in 0..=4 {
        let v = max * k as f64 / 4.0;
        let y = H - PAD - (H - 2.0 * PAD) * k as f64 / 4.0;
        let _ = writeln!(
            s,
            "<line x1=\"{PAD}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"#ddd\"/><text x=\"{}\" y=\"{}\" text-anchor=\"end\">{v:.0}</text>",
            W - 180.0,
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

/// The top of the y axis: 10 % above the largest value (at least 1).
fn y_max(methods: &[(String, Vec<Option<f64>>)]) -> f64 {
    methods
        .iter()
        .flat_map(|(_, v)| v.iter().flatten())
        .fold(1.0f64, |a, b| a.max(*b))
        * 1.1
}

/// Grouped bars: one group per metric in `metrics`, one bar per method.
pub fn bars(title: &str, metrics: &[&str], methods: &[(String, Vec<Option<f64>>)]) -> String {
    let mut s = header(title);
    let max = y_max(methods);
    y_axis(&mut s, max, "mm");
    let group = (W - 180.0 - PAD) / metrics.len() as f64;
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
    legend(
        &mut s,
        &methods.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>(),
    );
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
    let mut s = header(title);
    let max = y_max(methods);
    y_axis(&mut s, max, y_label);
    let step = (W - 180.0 - PAD - 20.0) / (xs.len().max(2) - 1) as f64;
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
    legend(
        &mut s,
        &methods.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>(),
    );
    s.push_str("</svg>\n");
    s
}

/// Top-down (x, y) paths in metres, one per series, on equal axes.
pub fn paths(title: &str, series: &[(String, Vec<[f64; 2]>)]) -> String {
    let mut s = header(title);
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
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-3);
    let size = H - 2.0 * PAD;
    let map = |p: [f64; 2]| {
        (
            PAD + (p[0] - lo[0]) / span * size,
            H - PAD - (p[1] - lo[1]) / span * size,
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
    legend(
        &mut s,
        &series.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>(),
    );
    s.push_str("</svg>\n");
    s
}
