//! A small, dependency-free SVG line-chart writer for reports: labelled axes with ticks,
//! several series (lines and/or markers), horizontal reference lines and a legend.
//!
//! ```
//! use ems::svg::{Chart, Series};
//! let mut c = Chart::new("PUF-VUF", "PUF", "VUF (%)");
//! c.series.push(Series::line("Y-Yg", "#1f77b4", vec![(0.0, 0.0), (0.3, 3.0)]));
//! c.hline(3.0, "3 %");
//! let svg = c.render(640.0, 420.0);
//! assert!(svg.starts_with("<svg") && svg.contains("Y-Yg"));
//! ```

use std::fmt::Write;

/// One data series.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// CSS colour.
    pub color: String,
    /// (x, y) points in data units.
    pub points: Vec<(f64, f64)>,
    /// Draw a polyline through the points.
    pub line: bool,
    /// Draw a marker at each point.
    pub markers: bool,
    /// Stroke opacity (faint scatter clouds use < 1).
    pub opacity: f64,
}

impl Series {
    /// A line with markers.
    pub fn line(label: &str, color: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            color: color.into(),
            points,
            line: true,
            markers: true,
            opacity: 1.0,
        }
    }

    /// Markers only, faint, not in the legend when the label is empty.
    pub fn scatter(label: &str, color: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            color: color.into(),
            points,
            line: false,
            markers: true,
            opacity: 0.25,
        }
    }
}

/// A chart.
#[derive(Debug, Clone)]
pub struct Chart {
    /// Title.
    pub title: String,
    /// X-axis label.
    pub x_label: String,
    /// Y-axis label.
    pub y_label: String,
    /// Series.
    pub series: Vec<Series>,
    /// Horizontal reference lines (y, label).
    pub hlines: Vec<(f64, String)>,
    /// Fixed x range (else from the data).
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range (else from the data).
    pub y_range: Option<(f64, f64)>,
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A "nice" tick step for a span.
fn tick_step(span: f64) -> f64 {
    if span.is_nan() || span <= 0.0 || !span.is_finite() {
        return 1.0;
    }
    let raw = span / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    let nice = if f < 1.5 {
        1.0
    } else if f < 3.5 {
        2.0
    } else if f < 7.5 {
        5.0
    } else {
        10.0
    };
    nice * mag
}

impl Chart {
    /// An empty chart.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            hlines: Vec::new(),
            x_range: None,
            y_range: None,
        }
    }

    /// Adds a horizontal reference line.
    pub fn hline(&mut self, y: f64, label: &str) {
        self.hlines.push((y, label.into()));
    }

    fn ranges(&self) -> ((f64, f64), (f64, f64)) {
        let pts = self
            .series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|(x, y)| x.is_finite() && y.is_finite());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        for (y, _) in &self.hlines {
            y0 = y0.min(*y);
            y1 = y1.max(*y);
        }
        if x0 > x1 {
            (x0, x1) = (0.0, 1.0);
        }
        if y0 > y1 {
            (y0, y1) = (0.0, 1.0);
        }
        if x1 - x0 < 1e-12 {
            x1 = x0 + 1.0;
        }
        if y1 - y0 < 1e-12 {
            y1 = y0 + 1.0;
        }
        let pad = 0.05 * (y1 - y0);
        (
            self.x_range.unwrap_or((x0, x1)),
            self.y_range.unwrap_or((y0.min(0.0), y1 + pad)),
        )
    }

    /// Renders the chart as a standalone SVG document of the given size (px).
    pub fn render(&self, width: f64, height: f64) -> String {
        self.render_with_id(width, height, "plot")
    }

    /// Like [`Chart::render`] with the clip-path id `id` (unique per document when
    /// several charts are stacked).
    pub fn render_with_id(&self, width: f64, height: f64, id: &str) -> String {
        let (ml, mr, mt, mb) = (70.0, 20.0, 40.0, 55.0);
        let (pw, ph) = (width - ml - mr, height - mt - mb);
        let ((x0, x1), (y0, y1)) = self.ranges();
        let sx = |x: f64| ml + (x - x0) / (x1 - x0) * pw;
        let sy = |y: f64| mt + ph - (y - y0) / (y1 - y0) * ph;
        let mut o = String::new();
        let _ = write!(
            o,
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" viewBox=\"0 0 {width} {height}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
        );
        let _ = writeln!(
            o,
            "<text x=\"{}\" y=\"22\" text-anchor=\"middle\" font-size=\"15\">{}</text>",
            width / 2.0,
            esc(&self.title)
        );
        // Grid and ticks.
        let xs = tick_step(x1 - x0);
        let mut t = (x0 / xs).ceil() * xs;
        while t <= x1 + 1e-9 * xs {
            let x = sx(t);
            let _ = writeln!(o, "<line x1=\"{x:.1}\" y1=\"{mt}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#e5e5e5\"/><text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>", mt + ph, mt + ph + 16.0, fmt_tick(t, xs));
            t += xs;
        }
        let ys = tick_step(y1 - y0);
        let mut t = (y0 / ys).ceil() * ys;
        while t <= y1 + 1e-9 * ys {
            let y = sy(t);
            let _ = writeln!(o, "<line x1=\"{ml}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#e5e5e5\"/><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>", ml + pw, ml - 6.0, y + 4.0, fmt_tick(t, ys));
            t += ys;
        }
        let _ = writeln!(
            o,
            "<rect x=\"{ml}\" y=\"{mt}\" width=\"{pw}\" height=\"{ph}\" fill=\"none\" stroke=\"black\"/>"
        );
        let _ = writeln!(
            o,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            ml + pw / 2.0,
            height - 14.0,
            esc(&self.x_label)
        );
        let _ = writeln!(
            o,
            "<text transform=\"translate(18,{:.1}) rotate(-90)\" text-anchor=\"middle\">{}</text>",
            mt + ph / 2.0,
            esc(&self.y_label)
        );
        for (y, label) in &self.hlines {
            let py = sy(*y);
            let _ = writeln!(o, "<line x1=\"{ml}\" y1=\"{py:.1}\" x2=\"{:.1}\" y2=\"{py:.1}\" stroke=\"#c00\" stroke-dasharray=\"6,4\"/><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\" fill=\"#c00\">{}</text>", ml + pw, ml + pw - 4.0, py - 4.0, esc(label));
        }
        let _ = writeln!(
            o,
            "<clipPath id=\"{id}\"><rect x=\"{ml}\" y=\"{mt}\" width=\"{pw}\" height=\"{ph}\"/></clipPath><g clip-path=\"url(#{id})\">"
        );
        for s in &self.series {
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .map(|&(x, y)| (sx(x), sy(y)))
                .collect();
            if s.line && pts.len() > 1 {
                let d: Vec<String> = pts.iter().map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
                let _ = writeln!(o, "<polyline points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"2\" stroke-opacity=\"{}\"/>", d.join(" "), s.color, s.opacity);
            }
            if s.markers {
                for (x, y) in &pts {
                    let _ = writeln!(o, "<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"2.5\" fill=\"{}\" fill-opacity=\"{}\"/>", s.color, s.opacity);
                }
            }
        }
        let _ = writeln!(o, "</g>");
        // Legend.
        let mut ly = mt + 14.0;
        for s in self.series.iter().filter(|s| !s.label.is_empty()) {
            let lx = ml + 12.0;
            let _ = writeln!(o, "<line x1=\"{lx}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"{}\" stroke-width=\"3\"/><text x=\"{:.1}\" y=\"{:.1}\">{}</text>", ly - 4.0, lx + 22.0, ly - 4.0, s.color, lx + 28.0, ly, esc(&s.label));
            ly += 16.0;
        }
        o.push_str("</svg>\n");
        o
    }
}

/// Several charts stacked vertically in one SVG document, each `width` x `height`.
pub fn stack(charts: &[Chart], width: f64, height: f64) -> String {
    let total = height * charts.len() as f64;
    let mut o = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{total}\" viewBox=\"0 0 {width} {total}\">\n"
    );
    for (i, c) in charts.iter().enumerate() {
        let inner = c.render_with_id(width, height, &format!("plot{i}"));
        let inner = inner.replacen(
            "<svg ",
            &format!("<svg x=\"0\" y=\"{}\" ", height * i as f64),
            1,
        );
        o.push_str(&inner);
    }
    o.push_str("</svg>\n");
    o
}

fn fmt_tick(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    format!("{v:.decimals$}")
}
