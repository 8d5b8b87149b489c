//! A small, dependency-free SVG chart writer for reports: labelled axes with units and
//! ticks, several series (lines, markers, filled bands for stacked areas), horizontal
//! reference lines labelled inside the plot, shaded horizontal ranges (e.g. ANSI C84.1
//! range A/B), point notes, and a legend outside the data (to the right of the plot).
//! [`PALETTE`] is the Okabe-Ito colour-blind-safe palette; [`DASHES`] adds a second cue.
//!
//! ```
//! use ems::svg::{Chart, Series, PALETTE};
//! let mut c = Chart::new("PUF-VUF", "PUF (ratio)", "VUF (%)");
//! c.series.push(Series::line("Y-Yg", PALETTE[0], vec![(0.0, 0.0), (0.3, 3.0)]));
//! c.hline(3.0, "VUF limit 3 %");
//! let svg = c.render(640.0, 420.0);
//! assert!(svg.starts_with("<svg") && svg.contains("Y-Yg"));
//! ```

use std::fmt::Write;

/// Okabe & Ito's colour-blind-safe palette (blue, vermillion, bluish green, orange,
/// reddish purple, sky blue, yellow, black).
pub const PALETTE: [&str; 8] = [
    "#0072B2", "#D55E00", "#009E73", "#E69F00", "#CC79A7", "#56B4E9", "#F0E442", "#000000",
];

/// Dash patterns used with [`PALETTE`] so that series differ by more than colour.
pub const DASHES: [&str; 4] = ["", "7,3", "2,2", "9,3,2,3"];

/// Colour of limit lines and their labels.
pub const LIMIT_COLOR: &str = "#B00020";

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
    /// Dash pattern of the line (`""`: solid).
    pub dash: String,
    /// A filled band between `points` (upper edge) and these points (lower edge, same
    /// x), e.g. one layer of a stacked area.
    pub fill_to: Option<Vec<(f64, f64)>>,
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
            dash: String::new(),
            fill_to: None,
        }
    }

    /// Markers only, faint, not in the legend when the label is empty.
    pub fn scatter(label: &str, color: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            line: false,
            opacity: 0.25,
            ..Self::line(label, color, points)
        }
    }

    /// A line without markers, with a dash pattern.
    pub fn plain(label: &str, color: &str, dash: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            markers: false,
            dash: dash.into(),
            ..Self::line(label, color, points)
        }
    }

    /// A filled band from `lower` up to `upper` (a layer of a stacked area).
    pub fn band(label: &str, color: &str, upper: Vec<(f64, f64)>, lower: Vec<(f64, f64)>) -> Self {
        Self {
            markers: false,
            opacity: 0.85,
            fill_to: Some(lower),
            ..Self::line(label, color, upper)
        }
    }
}

/// A shaded horizontal range (y0..y1) with a label inside the plot.
#[derive(Debug, Clone)]
pub struct Range {
    /// Lower edge.
    pub y0: f64,
    /// Upper edge.
    pub y1: f64,
    /// Label.
    pub label: String,
    /// CSS fill colour.
    pub color: String,
}

/// A chart.
#[derive(Debug, Clone)]
pub struct Chart {
    /// Title.
    pub title: String,
    /// X-axis label, with its unit.
    pub x_label: String,
    /// Y-axis label, with its unit.
    pub y_label: String,
    /// Series.
    pub series: Vec<Series>,
    /// Horizontal reference lines (y, label).
    pub hlines: Vec<(f64, String)>,
    /// Shaded horizontal ranges, drawn under the data.
    pub ranges: Vec<Range>,
    /// Notes at points (x, y, text), e.g. the worst value and where.
    pub notes: Vec<(f64, f64, String)>,
    /// Fixed x range (else from the data).
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range (else from the data, the reference lines and the ranges).
    pub y_range: Option<(f64, f64)>,
    /// Start the y axis at zero when the data are all positive.
    pub y_from_zero: bool,
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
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

/// Width of the legend column right of the plot, px.
const LEGEND_W: f64 = 190.0;

impl Chart {
    /// An empty chart.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            hlines: Vec::new(),
            ranges: Vec::new(),
            notes: Vec::new(),
            x_range: None,
            y_range: None,
            y_from_zero: true,
        }
    }

    /// Adds a horizontal reference line.
    pub fn hline(&mut self, y: f64, label: &str) {
        self.hlines.push((y, label.into()));
    }

    /// Adds a shaded horizontal range.
    pub fn range(&mut self, y0: f64, y1: f64, label: &str, color: &str) {
        self.ranges.push(Range {
            y0,
            y1,
            label: label.into(),
            color: color.into(),
        });
    }

    fn ranges_xy(&self) -> ((f64, f64), (f64, f64)) {
        let pts = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().chain(s.fill_to.iter().flatten()))
            .filter(|(x, y)| x.is_finite() && y.is_finite());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        for y in self
            .hlines
            .iter()
            .map(|h| h.0)
            .chain(self.ranges.iter().flat_map(|r| [r.y0, r.y1]))
            .filter(|y| y.is_finite())
        {
            y0 = y0.min(y);
            y1 = y1.max(y);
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
        if self.y_from_zero && y0 > 0.0 {
            y0 = 0.0;
        }
        if y1 - y0 < 1e-12 {
            // A flat series: a band of +-2 % around it (at least +-0.5 around zero).
            let h = (0.02 * y0.abs()).max(if y0 == 0.0 { 0.5 } else { 1e-6 });
            (y0, y1) = (if y0 == 0.0 { 0.0 } else { y0 - h }, y1 + h);
        }
        // Padding on both sides, so that no reference line lies on the frame.
        let pad = 0.06 * (y1 - y0);
        (
            self.x_range.unwrap_or((x0, x1)),
            self.y_range
                .unwrap_or((if y0 == 0.0 { 0.0 } else { y0 - pad }, y1 + pad)),
        )
    }

    /// Renders the chart as a standalone SVG document of the given size (px); the
    /// legend takes a column of the width right of the plot.
    pub fn render(&self, width: f64, height: f64) -> String {
        self.render_with_id(width, height, "plot")
    }

    /// Like [`Chart::render`] with the clip-path id `id` (unique per document when
    /// several charts are stacked).
    pub fn render_with_id(&self, width: f64, height: f64, id: &str) -> String {
        let (ml, mr, mt, mb) = (70.0, 20.0 + LEGEND_W, 40.0, 50.0);
        let (pw, ph) = ((width - ml - mr).max(50.0), (height - mt - mb).max(50.0));
        let ((x0, x1), (y0, y1)) = self.ranges_xy();
        let sx = |x: f64| ml + (x - x0) / (x1 - x0) * pw;
        let sy = |y: f64| mt + ph - (y - y0) / (y1 - y0) * ph;
        let mut o = String::new();
        let _ = write!(
            o,
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" viewBox=\"0 0 {width} {height}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
        );
        let _ = writeln!(
            o,
            "<text x=\"{:.1}\" y=\"22\" text-anchor=\"middle\" font-size=\"15\">{}</text>",
            ml + pw / 2.0,
            esc(&self.title)
        );
        let _ = writeln!(
            o,
            "<clipPath id=\"{id}\"><rect x=\"{ml}\" y=\"{mt}\" width=\"{pw}\" height=\"{ph}\"/></clipPath>"
        );
        // Shaded ranges under everything.
        let _ = writeln!(o, "<g clip-path=\"url(#{id})\">");
        for r in &self.ranges {
            let (a, b) = (sy(r.y1.min(y1)), sy(r.y0.max(y0)));
            let _ = writeln!(
                o,
                "<rect x=\"{ml}\" y=\"{a:.1}\" width=\"{pw}\" height=\"{:.1}\" fill=\"{}\" fill-opacity=\"0.35\"/>",
                (b - a).max(0.0),
                r.color
            );
        }
        let _ = writeln!(o, "</g>");
        // Grid and ticks.
        x_grid(&mut o, (x0, x1), &sx, mt, ph);
        let ys = tick_step(y1 - y0);
        let mut t = (y0 / ys).ceil() * ys;
        while t <= y1 + 1e-9 * ys {
            let y = sy(t);
            let _ = writeln!(o, "<line x1=\"{ml}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#e5e5e5\"/><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>", ml + pw, ml - 6.0, y + 4.0, fmt_tick(t, ys));
            t += ys;
        }
        let _ = writeln!(
            o,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            ml + pw / 2.0,
            height - 12.0,
            esc(&self.x_label)
        );
        let _ = writeln!(
            o,
            "<text transform=\"translate(18,{:.1}) rotate(-90)\" text-anchor=\"middle\">{}</text>",
            mt + ph / 2.0,
            esc(&self.y_label)
        );
        // Data.
        let _ = writeln!(o, "<g clip-path=\"url(#{id})\">");
        let screen = |v: &[(f64, f64)]| -> Vec<(f64, f64)> {
            v.iter()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .map(|&(x, y)| (sx(x), sy(y)))
                .collect()
        };
        for s in &self.series {
            let pts = screen(&s.points);
            if let Some(lower) = &s.fill_to {
                let mut poly = pts.clone();
                poly.extend(screen(lower).into_iter().rev());
                if poly.len() > 2 {
                    let d: Vec<String> =
                        poly.iter().map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
                    let _ = writeln!(
                        o,
                        "<polygon points=\"{}\" fill=\"{}\" fill-opacity=\"{}\" stroke=\"none\"/>",
                        d.join(" "),
                        s.color,
                        s.opacity
                    );
                }
                continue;
            }
            if s.line && pts.len() > 1 {
                let d: Vec<String> = pts.iter().map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
                let dash = if s.dash.is_empty() {
                    String::new()
                } else {
                    format!(" stroke-dasharray=\"{}\"", s.dash)
                };
                let _ = writeln!(o, "<polyline points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"2\" stroke-opacity=\"{}\"{dash}/>", d.join(" "), s.color, s.opacity);
            }
            if s.markers {
                for (x, y) in &pts {
                    let _ = writeln!(o, "<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"2.5\" fill=\"{}\" fill-opacity=\"{}\"/>", s.color, s.opacity);
                }
            }
        }
        let _ = writeln!(o, "</g>");
        // Reference lines, labelled inside the plot just above (or below, near the top)
        // the line, on a white halo.
        let halo =
            "paint-order=\"stroke\" stroke=\"white\" stroke-width=\"4\" stroke-linejoin=\"round\"";
        // Labels of lines closer than a text line apart move right, one slot each.
        let mut placed: Vec<(f64, f64)> = Vec::new();
        for (y, label) in &self.hlines {
            if !y.is_finite() || *y < y0 || *y > y1 {
                continue;
            }
            let py = sy(*y);
            let ty = if py - mt < 16.0 { py + 14.0 } else { py - 4.0 };
            let mut tx = ml + 6.0;
            while placed
                .iter()
                .any(|&(x, y)| (x - tx).abs() < 1.0 && (y - ty).abs() < 13.0)
            {
                tx += 170.0;
            }
            placed.push((tx, ty));
            let _ = writeln!(o, "<line x1=\"{ml}\" y1=\"{py:.1}\" x2=\"{:.1}\" y2=\"{py:.1}\" stroke=\"{LIMIT_COLOR}\" stroke-width=\"1.5\" stroke-dasharray=\"6,4\"/><text x=\"{tx:.1}\" y=\"{ty:.1}\" fill=\"{LIMIT_COLOR}\" {halo}>{}</text>", ml + pw, esc(label));
        }
        for (x, y, text) in &self.notes {
            if !(x.is_finite() && y.is_finite()) {
                continue;
            }
            let (px, py) = (sx(*x).clamp(ml, ml + pw), sy(*y).clamp(mt, mt + ph));
            let anchor = if px > ml + pw * 0.6 { "end" } else { "start" };
            let dx = if anchor == "end" { -8.0 } else { 8.0 };
            let ty = if py > mt + ph - 20.0 {
                py - 8.0
            } else {
                py + 16.0
            };
            let _ = writeln!(
                o,
                "<circle cx=\"{px:.1}\" cy=\"{py:.1}\" r=\"4\" fill=\"none\" stroke=\"black\" stroke-width=\"1.5\"/><text x=\"{:.1}\" y=\"{ty:.1}\" text-anchor=\"{anchor}\" {halo}>{}</text>",
                px + dx,
                esc(text)
            );
        }
        let _ = writeln!(
            o,
            "<rect x=\"{ml}\" y=\"{mt}\" width=\"{pw}\" height=\"{ph}\" fill=\"none\" stroke=\"black\"/>"
        );
        // Legend, right of the plot: series, then shaded ranges; in columns when the
        // entries outgrow the plot's height.
        let entries: Vec<(&str, &str, f64, Option<&str>)> = self
            .series
            .iter()
            .filter(|s| !s.label.is_empty())
            .map(|s| {
                (
                    s.label.as_str(),
                    s.color.as_str(),
                    s.opacity,
                    if s.fill_to.is_some() {
                        None
                    } else {
                        Some(s.dash.as_str())
                    },
                )
            })
            .chain(
                self.ranges
                    .iter()
                    .map(|r| (r.label.as_str(), r.color.as_str(), 1.0, None)),
            )
            .collect();
        let per_col = ((ph / 16.0).floor() as usize).max(1);
        let cols = entries.len().div_ceil(per_col).max(1);
        let col_w = LEGEND_W / cols as f64;
        let font = if cols > 1 { 10.0 } else { 12.0 };
        for (i, (label, color, opacity, dash)) in entries.into_iter().enumerate() {
            let lx = ml + pw + 14.0 + col_w * (i / per_col) as f64;
            let ly = mt + 10.0 + 16.0 * (i % per_col) as f64;
            let sw = if cols > 1 { 14.0 } else { 22.0 };
            match dash {
                None => {
                    let _ = writeln!(o, "<rect x=\"{lx:.1}\" y=\"{:.1}\" width=\"{sw}\" height=\"10\" fill=\"{color}\" fill-opacity=\"{opacity}\" stroke=\"#999\" stroke-width=\"0.5\"/>", ly - 9.0);
                }
                Some(dash) => {
                    let dash = if dash.is_empty() {
                        String::new()
                    } else {
                        format!(" stroke-dasharray=\"{dash}\"")
                    };
                    let _ = writeln!(o, "<line x1=\"{lx:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"{color}\" stroke-width=\"3\"{dash}/>", ly - 4.0, lx + sw, ly - 4.0);
                }
            }
            let _ = writeln!(
                o,
                "<text x=\"{:.1}\" y=\"{ly:.1}\" font-size=\"{font}\">{}</text>",
                lx + sw + 5.0,
                esc(label)
            );
        }
        o.push_str("</svg>\n");
        o
    }
}

/// Several charts stacked vertically in one SVG document, each `width` x `height`.
pub fn stack(charts: &[Chart], width: f64, height: f64) -> String {
    stack_with_prefix(charts, width, height, "plot")
}

/// [`stack`] with clip-path ids `<prefix><i>` (unique when several stacks share a page).
pub fn stack_with_prefix(charts: &[Chart], width: f64, height: f64, prefix: &str) -> String {
    let total = height * charts.len() as f64;
    let mut o = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{total}\" viewBox=\"0 0 {width} {total}\">\n"
    );
    for (i, c) in charts.iter().enumerate() {
        let inner = c.render_with_id(width, height, &format!("{prefix}{i}"));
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

/// One row of a [`timeline`]: a label and its spans (x0, x1, tooltip).
#[derive(Debug, Clone)]
pub struct TimelineRow {
    /// Row label.
    pub label: String,
    /// CSS colour of the spans.
    pub color: String,
    /// Spans (x0, x1, tooltip).
    pub spans: Vec<(f64, f64, String)>,
}

/// A timeline (one row per label, a bar where it holds), `width` px wide, over
/// `x_range`, with the x axis labelled `x_label`.
pub fn timeline(
    title: &str,
    x_label: &str,
    rows: &[TimelineRow],
    x_range: (f64, f64),
    width: f64,
) -> String {
    let (ml, mr, mt, row_h) = (190.0, 20.0, 34.0, 20.0);
    let pw = (width - ml - mr).max(50.0);
    let ph = row_h * rows.len().max(1) as f64;
    let height = mt + ph + 44.0;
    let (x0, x1) = if x_range.1 > x_range.0 {
        x_range
    } else {
        (x_range.0, x_range.0 + 1.0)
    };
    let sx = |x: f64| ml + (x - x0) / (x1 - x0) * pw;
    let mut o = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" viewBox=\"0 0 {width} {height}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n<text x=\"{:.1}\" y=\"20\" text-anchor=\"middle\" font-size=\"15\">{}</text>\n",
        ml + pw / 2.0,
        esc(title)
    );
    x_grid(&mut o, (x0, x1), &sx, mt, ph);
    for (i, r) in rows.iter().enumerate() {
        let y = mt + row_h * i as f64;
        let _ = writeln!(
            o,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
            ml - 6.0,
            y + row_h * 0.7,
            esc(&r.label)
        );
        for (a, b, tip) in &r.spans {
            let (xa, xb) = (sx(a.max(x0)), sx(b.min(x1)));
            let _ = writeln!(
                o,
                "<rect x=\"{xa:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{}\"><title>{}</title></rect>",
                y + 3.0,
                (xb - xa).max(1.0),
                row_h - 6.0,
                r.color,
                esc(tip)
            );
        }
    }
    let _ = writeln!(
        o,
        "<rect x=\"{ml}\" y=\"{mt}\" width=\"{pw}\" height=\"{ph}\" fill=\"none\" stroke=\"black\"/>\n<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>\n</svg>",
        ml + pw / 2.0,
        height - 8.0,
        esc(x_label)
    );
    o
}

/// Vertical grid lines with their tick labels under the plot (top `mt`, height `ph`).
fn x_grid(o: &mut String, (x0, x1): (f64, f64), sx: &dyn Fn(f64) -> f64, mt: f64, ph: f64) {
    let xs = tick_step(x1 - x0);
    let mut t = (x0 / xs).ceil() * xs;
    while t <= x1 + 1e-9 * xs {
        let x = sx(t);
        let _ = writeln!(o, "<line x1=\"{x:.1}\" y1=\"{mt}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#e5e5e5\"/><text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>", mt + ph, mt + ph + 16.0, fmt_tick(t, xs));
        t += xs;
    }
}

fn fmt_tick(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    // A tick at zero reached by adding steps may be -1e-17: never print "-0".
    let v = if v.abs() < step * 1e-6 { 0.0 } else { v };
    format!("{v:.decimals$}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_never_print_negative_zero() {
        assert_eq!(fmt_tick(-1e-17, 0.1), "0.0");
        assert_eq!(fmt_tick(-0.0, 1.0), "0");
        assert_eq!(fmt_tick(-0.2, 0.1), "-0.2");
        let mut c = Chart::new("t", "x (h)", "y (kW)");
        c.series
            .push(Series::line("s", PALETTE[0], vec![(0.0, -0.3), (1.0, 0.3)]));
        let svg = c.render(600.0, 300.0);
        assert!(!svg.contains(">-0<") && !svg.contains(">-0.0<"), "{svg}");
    }

    #[test]
    fn legend_sits_right_of_the_plot_and_limits_inside() {
        let mut c = Chart::new("t", "x (h)", "y (kW)");
        c.series.push(Series::line(
            "series one",
            PALETTE[1],
            vec![(0.0, 0.0), (1.0, 10.0)],
        ));
        c.hline(10.0, "limit 10 kW");
        let (w, h) = (800.0, 300.0);
        let svg = c.render(w, h);
        // Plot frame: x from 70 to w - 20 - LEGEND_W.
        let right = w - 20.0 - LEGEND_W;
        let at = svg.find(">series one<").unwrap();
        let start = svg[..at].rfind("<text x=\"").unwrap() + "<text x=\"".len();
        let legend_x: f64 = svg[start..].split('"').next().unwrap().parse().unwrap();
        assert!(
            legend_x > right,
            "legend at {legend_x}, plot ends at {right}"
        );
        // The limit line is inside the frame (padding), and so is its label.
        let label_y: f64 = svg
            .split("y=\"")
            .find_map(|s| {
                s.split_once("\" fill=\"#B00020\"")
                    .filter(|(_, rest)| rest.contains(">limit 10 kW<"))
                    .and_then(|(y, _)| y.parse().ok())
            })
            .unwrap();
        assert!(label_y > 40.0 && label_y < h - 50.0, "label at y {label_y}");
    }

    #[test]
    fn timeline_draws_a_bar_per_span() {
        let rows = vec![TimelineRow {
            label: "rating".into(),
            color: PALETTE[0].into(),
            spans: vec![(8.0, 9.0, "a".into()), (10.0, 10.5, "b".into())],
        }];
        let svg = timeline("t", "time of day (h)", &rows, (7.0, 19.0), 900.0);
        assert_eq!(svg.matches("<title>").count(), 2);
        // 8..9 h of 7..19 h over 690 px: 57.5 px wide.
        assert!(svg.contains("width=\"57.5\""), "{svg}");
    }
}
