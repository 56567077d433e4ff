//! A small SVG chart writer: documents, plot frames with ticks and labels,
//! polylines, ellipses, markers and legends.
//!
//! Written for the figures of [`crate::plot`] rather than using a plotting
//! crate so that every element carries a semantic `class` (and `data-agent`
//! where it belongs to one agent), ids are unique per figure (figures are
//! inlined together in one HTML report), and numbers are printed with fixed
//! decimals (same log -> byte-identical SVG). Styling is by attributes only,
//! never by a `<style>` sheet, because an inline SVG's style sheet would apply
//! to the whole HTML page. Coordinates in this module are pixels unless a name
//! says data.

use std::fmt::Write as _;

/// Ten distinguishable colours (the common "category10" palette), cycled by agent index.
pub const PALETTE: [&str; 10] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf",
];

/// The colour of the agent at `index` in ascending id order.
pub fn colour(index: usize) -> &'static str {
    PALETTE[index % PALETTE.len()]
}

/// Escapes text for XML character data and attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// An SVG document being written.
pub struct Svg {
    buf: String,
    id_prefix: String,
    next_id: usize,
}

impl Svg {
    /// Starts a `width` x `height` pixel document with a white background and a
    /// `<title>`. `id_prefix` makes the document's ids unique in a page.
    pub fn new(width: f64, height: f64, id_prefix: &str, title: &str) -> Self {
        let mut buf = String::with_capacity(1 << 16);
        let _ = write!(
            buf,
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width:.0}\" height=\"{height:.0}\" \
             viewBox=\"0 0 {width:.0} {height:.0}\" font-family=\"sans-serif\" class=\"figure {id_prefix}\">\n\
             <title>{}</title>\n\
             <rect class=\"background\" x=\"0\" y=\"0\" width=\"{width:.0}\" height=\"{height:.0}\" fill=\"#ffffff\"/>\n",
            escape(title)
        );
        Self {
            buf,
            id_prefix: id_prefix.to_string(),
            next_id: 0,
        }
    }

    /// A fresh id, unique in this document and prefixed for the page.
    pub fn fresh_id(&mut self, what: &str) -> String {
        self.next_id += 1;
        format!("{}-{what}-{}", self.id_prefix, self.next_id)
    }

    /// Appends raw markup.
    pub fn raw(&mut self, s: &str) {
        self.buf.push_str(s);
    }

    /// Text at (x, y); `anchor` is start, middle or end; `rotate` in degrees about (x, y).
    #[allow(clippy::too_many_arguments)]
    pub fn text(
        &mut self,
        x: f64,
        y: f64,
        anchor: &str,
        size: f64,
        class: &str,
        rotate: Option<f64>,
        content: &str,
    ) {
        let transform = match rotate {
            Some(a) => format!(" transform=\"rotate({a:.0} {x:.1} {y:.1})\""),
            None => String::new(),
        };
        let _ = writeln!(
            self.buf,
            "<text class=\"{class}\" x=\"{x:.1}\" y=\"{y:.1}\" text-anchor=\"{anchor}\" font-size=\"{size:.0}\" fill=\"#222222\"{transform}>{}</text>",
            escape(content)
        );
    }

    /// A straight line. `dash` is an SVG dash array or empty for solid.
    #[allow(clippy::too_many_arguments)]
    pub fn line(
        &mut self,
        (x1, y1): (f64, f64),
        (x2, y2): (f64, f64),
        stroke: &str,
        width: f64,
        dash: &str,
        class: &str,
    ) {
        let dash = dash_attr(dash);
        let _ = writeln!(
            self.buf,
            "<line class=\"{class}\" x1=\"{x1:.1}\" y1=\"{y1:.1}\" x2=\"{x2:.1}\" y2=\"{y2:.1}\" stroke=\"{stroke}\" stroke-width=\"{width}\"{dash}/>"
        );
    }

    /// A polyline through pixel points; `extra` is appended inside the tag
    /// (e.g. ` data-agent="3"`). Fewer than two points write nothing.
    #[allow(clippy::too_many_arguments)]
    pub fn polyline(
        &mut self,
        points: &[(f64, f64)],
        stroke: &str,
        width: f64,
        opacity: f64,
        dash: &str,
        class: &str,
        extra: &str,
    ) {
        if points.len() < 2 {
            return;
        }
        let _ = write!(self.buf, "<polyline class=\"{class}\"{extra} points=\"");
        for (k, (x, y)) in points.iter().enumerate() {
            if k > 0 {
                self.buf.push(' ');
            }
            let _ = write!(self.buf, "{x:.1},{y:.1}");
        }
        let dash = dash_attr(dash);
        let _ = writeln!(
            self.buf,
            "\" fill=\"none\" stroke=\"{stroke}\" stroke-width=\"{width}\" stroke-opacity=\"{opacity:.2}\" stroke-linejoin=\"round\"{dash}/>"
        );
    }

    /// An axis-aligned ellipse outline.
    #[allow(clippy::too_many_arguments)]
    pub fn ellipse(
        &mut self,
        (cx, cy): (f64, f64),
        (rx, ry): (f64, f64),
        stroke: &str,
        width: f64,
        dash: &str,
        class: &str,
        extra: &str,
    ) {
        let dash = dash_attr(dash);
        let _ = writeln!(
            self.buf,
            "<ellipse class=\"{class}\"{extra} cx=\"{cx:.1}\" cy=\"{cy:.1}\" rx=\"{rx:.1}\" ry=\"{ry:.1}\" fill=\"none\" stroke=\"{stroke}\" stroke-width=\"{width}\"{dash}/>"
        );
    }

    /// A circle marker; `fill` "none" for hollow.
    #[allow(clippy::too_many_arguments)]
    pub fn circle(
        &mut self,
        (cx, cy): (f64, f64),
        r: f64,
        fill: &str,
        stroke: &str,
        class: &str,
        extra: &str,
    ) {
        let _ = writeln!(
            self.buf,
            "<circle class=\"{class}\"{extra} cx=\"{cx:.1}\" cy=\"{cy:.1}\" r=\"{r:.1}\" fill=\"{fill}\" stroke=\"{stroke}\" stroke-width=\"1.5\"/>"
        );
    }

    /// A square marker of side `2 half` centred at (x, y).
    pub fn square(
        &mut self,
        (x, y): (f64, f64),
        half: f64,
        stroke: &str,
        class: &str,
        extra: &str,
    ) {
        let _ = writeln!(
            self.buf,
            "<rect class=\"{class}\"{extra} x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" stroke=\"{stroke}\" stroke-width=\"1.2\"/>",
            x - half,
            y - half,
            2.0 * half,
            2.0 * half
        );
    }

    /// Closes the document and returns its text.
    pub fn finish(mut self) -> String {
        self.buf.push_str("</svg>\n");
        self.buf
    }
}

/// Raw markup with `write!`.
impl std::fmt::Write for Svg {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        self.buf.push_str(s);
        Ok(())
    }
}

fn dash_attr(dash: &str) -> String {
    if dash.is_empty() {
        String::new()
    } else {
        format!(" stroke-dasharray=\"{dash}\"")
    }
}

/// A rectangular plot area mapping data coordinates to pixels.
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    /// Left edge, pixels.
    pub left: f64,
    /// Top edge, pixels.
    pub top: f64,
    /// Width, pixels.
    pub width: f64,
    /// Height, pixels.
    pub height: f64,
    /// Data range of the horizontal axis.
    pub x: (f64, f64),
    /// Data range of the vertical axis (min at the bottom).
    pub y: (f64, f64),
}

impl Frame {
    /// Pixel x of data x.
    pub fn px(&self, x: f64) -> f64 {
        self.left + (x - self.x.0) / (self.x.1 - self.x.0) * self.width
    }

    /// Pixel y of data y (up is up).
    pub fn py(&self, y: f64) -> f64 {
        self.top + self.height - (y - self.y.0) / (self.y.1 - self.y.0) * self.height
    }

    /// Pixel point of a data point.
    pub fn map(&self, (x, y): (f64, f64)) -> (f64, f64) {
        (self.px(x), self.py(y))
    }

    /// Pixels per data unit along x and y.
    pub fn scale(&self) -> (f64, f64) {
        (
            self.width / (self.x.1 - self.x.0),
            self.height / (self.y.1 - self.y.0),
        )
    }

    /// Draws the frame, grid, ticks with values, axis labels and a title, then
    /// opens a group clipped to the plot area; close it with [`Frame::end_clip`].
    pub fn begin(&self, svg: &mut Svg, title: &str, xlabel: &str, ylabel: &str) {
        let clip = svg.fresh_id("clip");
        let _ = writeln!(
            svg.buf,
            "<clipPath id=\"{clip}\"><rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\"/></clipPath>",
            self.left, self.top, self.width, self.height
        );
        let bottom = self.top + self.height;
        let right = self.left + self.width;
        svg.raw("<g class=\"axes\">\n");
        let xt = nice_ticks(self.x.0, self.x.1, (self.width / 80.0).max(2.0) as usize);
        let yt = nice_ticks(self.y.0, self.y.1, (self.height / 50.0).max(2.0) as usize);
        for &v in &xt.values {
            let x = self.px(v);
            svg.line((x, self.top), (x, bottom), "#e6e6e6", 1.0, "", "grid");
            svg.line((x, bottom), (x, bottom + 5.0), "#444444", 1.0, "", "tick x");
            svg.text(
                x,
                bottom + 18.0,
                "middle",
                11.0,
                "tick-label x",
                None,
                &xt.label(v),
            );
        }
        for &v in &yt.values {
            let y = self.py(v);
            svg.line((self.left, y), (right, y), "#e6e6e6", 1.0, "", "grid");
            svg.line(
                (self.left - 5.0, y),
                (self.left, y),
                "#444444",
                1.0,
                "",
                "tick y",
            );
            svg.text(
                self.left - 8.0,
                y + 4.0,
                "end",
                11.0,
                "tick-label y",
                None,
                &yt.label(v),
            );
        }
        let _ = writeln!(
            svg.buf,
            "<rect class=\"plot-area\" x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" stroke=\"#444444\" stroke-width=\"1\"/>",
            self.left, self.top, self.width, self.height
        );
        svg.text(
            self.left + self.width / 2.0,
            bottom + 40.0,
            "middle",
            13.0,
            "axis-label x",
            None,
            xlabel,
        );
        let yx = self.left - 52.0;
        let yy = self.top + self.height / 2.0;
        svg.text(yx, yy, "middle", 13.0, "axis-label y", Some(-90.0), ylabel);
        svg.text(
            self.left + self.width / 2.0,
            self.top - 10.0,
            "middle",
            14.0,
            "panel-title",
            None,
            title,
        );
        svg.raw("</g>\n");
        let _ = writeln!(svg.buf, "<g class=\"data\" clip-path=\"url(#{clip})\">");
    }

    /// Closes the clipped group opened by [`Frame::begin`].
    pub fn end_clip(&self, svg: &mut Svg) {
        svg.raw("</g>\n");
    }
}

/// Tick positions and the decimals to print them with.
#[derive(Debug, Clone, PartialEq)]
pub struct Ticks {
    /// Tick values in data units, ascending, within the range.
    pub values: Vec<f64>,
    /// Decimals needed to tell ticks apart.
    pub decimals: usize,
}

impl Ticks {
    /// The printed label of tick `v`.
    pub fn label(&self, v: f64) -> String {
        // Avoid "-0".
        let v = if v.abs() < 1e-12 { 0.0 } else { v };
        format!("{v:.*}", self.decimals)
    }
}

/// About `target` ticks at 1, 2 or 5 times a power of ten inside `[min, max]`.
pub fn nice_ticks(min: f64, max: f64, target: usize) -> Ticks {
    let span = max - min;
    if !(span.is_finite() && span > 0.0) {
        return Ticks {
            values: vec![min],
            decimals: 0,
        };
    }
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (min / step).ceil() as i64;
    let last = (max / step).floor() as i64;
    let values = (first..=last).map(|k| k as f64 * step).collect();
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    Ticks { values, decimals }
}

/// Pads a data range by `frac` of its span on both sides; an empty range
/// becomes one unit wide around its value.
pub fn pad_range(min: f64, max: f64, frac: f64) -> (f64, f64) {
    if !(min.is_finite() && max.is_finite()) {
        return (0.0, 1.0);
    }
    let span = max - min;
    if span <= 1e-9 * (min.abs() + max.abs()).max(1.0) {
        return (min - 0.5, max + 0.5);
    }
    (min - frac * span, max + frac * span)
}

/// One entry of a legend: a coloured sample and its text.
#[derive(Debug, Clone)]
pub struct LegendEntry {
    /// Label text.
    pub label: String,
    /// Stroke colour of the sample.
    pub colour: String,
    /// Dash array of the sample (empty for solid).
    pub dash: String,
    /// Sample kind: a line, a filled dot, a hollow dot or a hollow square.
    pub sample: Sample,
    /// Extra attributes for the entry's group (e.g. ` data-agent="3"`).
    pub extra: String,
}

/// How a legend entry's sample is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sample {
    /// A short line.
    Line,
    /// A filled circle.
    Dot,
    /// A hollow circle.
    Ring,
    /// A hollow square.
    Square,
}

/// Draws a legend box whose top-left corner is (x, y), one entry per 18 px.
/// At most `max_entries` are listed; the rest are summarised in one line.
pub fn legend(svg: &mut Svg, x: f64, y: f64, entries: &[LegendEntry], max_entries: usize) {
    svg.raw("<g class=\"legend\">\n");
    let shown = if entries.len() > max_entries {
        max_entries.saturating_sub(1)
    } else {
        entries.len()
    };
    for (k, e) in entries.iter().take(shown).enumerate() {
        let cy = y + 9.0 + 18.0 * k as f64;
        let _ = writeln!(svg.buf, "<g class=\"legend-entry\"{}>", e.extra);
        match e.sample {
            Sample::Line => svg.line(
                (x, cy),
                (x + 24.0, cy),
                &e.colour,
                2.5,
                &e.dash,
                "legend-sample",
            ),
            Sample::Dot => svg.circle(
                (x + 12.0, cy),
                4.0,
                &e.colour,
                &e.colour,
                "legend-sample",
                "",
            ),
            Sample::Ring => svg.circle((x + 12.0, cy), 4.0, "none", &e.colour, "legend-sample", ""),
            Sample::Square => svg.square((x + 12.0, cy), 3.5, &e.colour, "legend-sample", ""),
        }
        svg.text(
            x + 30.0,
            cy + 4.0,
            "start",
            12.0,
            "legend-label",
            None,
            &e.label,
        );
        svg.raw("</g>\n");
    }
    if shown < entries.len() {
        let cy = y + 9.0 + 18.0 * shown as f64;
        svg.text(
            x,
            cy + 4.0,
            "start",
            12.0,
            "legend-more",
            None,
            &format!("... and {} more", entries.len() - shown),
        );
    }
    svg.raw("</g>\n");
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn ticks_are_round_and_inside() {
        let t = nice_ticks(0.0, 100.0, 5);
        assert_eq!(t.values, vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]);
        assert_eq!(t.decimals, 0);
        let t = nice_ticks(-0.33, 0.33, 4);
        assert_eq!(t.decimals, 1);
        assert!(t.values.iter().all(|v| (-0.33..=0.33).contains(v)));
        assert_eq!(t.label(t.values[0]), "-0.2");
    }

    #[test]
    fn frame_maps_corners() {
        let f = Frame {
            left: 10.0,
            top: 20.0,
            width: 100.0,
            height: 50.0,
            x: (0.0, 10.0),
            y: (-5.0, 5.0),
        };
        assert_eq!(f.map((0.0, -5.0)), (10.0, 70.0));
        assert_eq!(f.map((10.0, 5.0)), (110.0, 20.0));
    }

    #[test]
    fn text_is_escaped() {
        let mut s = Svg::new(10.0, 10.0, "t", "a < b & \"c\"");
        s.text(0.0, 0.0, "start", 10.0, "x", None, "<i>");
        let out = s.finish();
        assert!(out.contains("<title>a &lt; b &amp; &quot;c&quot;</title>"));
        assert!(out.contains("&lt;i&gt;"));
        assert!(roxmltree::Document::parse(&out).is_ok());
    }
}
