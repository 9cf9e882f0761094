//! Reading back what a plot drew, from its SVG alone: texts with their positions, polylines and
//! marks by colour, and an axis' scale from its tick labels (a least-squares line through the
//! labels' positions against their values, so a time is checked against the axis as a reader of
//! the plot would read it, not against the plotting code's own mapping).
#![allow(dead_code)]

/// One `<text>`: its content (trimmed), position and `text-anchor`.
#[derive(Clone, Debug)]
pub struct Label {
    pub text: String,
    pub x: f64,
    pub y: f64,
    pub anchor: String,
}

/// A parsed SVG document's elements of interest.
pub struct Drawing {
    pub width: f64,
    pub height: f64,
    pub labels: Vec<Label>,
    /// Polylines: stroke colour and points.
    pub polylines: Vec<(String, Vec<(f64, f64)>)>,
    /// Circles: fill colour and centre.
    pub circles: Vec<(String, (f64, f64))>,
    /// Polygons: fill colour and vertices.
    pub polygons: Vec<(String, Vec<(f64, f64)>)>,
}

fn num(n: &roxmltree::Node, a: &str) -> f64 {
    n.attribute(a)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("<{}> without a numeric {a}", n.tag_name().name()))
}

fn points(n: &roxmltree::Node) -> Vec<(f64, f64)> {
    n.attribute("points")
        .unwrap_or("")
        .split_whitespace()
        .map(|p| {
            let (x, y) = p.split_once(',').expect("x,y");
            (x.parse().unwrap(), y.parse().unwrap())
        })
        .collect()
}

/// Parses an SVG document (panics when it is not well-formed XML).
pub fn parse(svg: &str) -> Drawing {
    let doc = roxmltree::Document::parse(svg).expect("well-formed SVG");
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg");
    let mut d = Drawing {
        width: num(&root, "width"),
        height: num(&root, "height"),
        labels: Vec::new(),
        polylines: Vec::new(),
        circles: Vec::new(),
        polygons: Vec::new(),
    };
    let colour = |n: &roxmltree::Node, a: &str| n.attribute(a).unwrap_or("").to_ascii_uppercase();
    for n in doc.descendants() {
        match n.tag_name().name() {
            "text" => d.labels.push(Label {
                text: n.text().unwrap_or("").trim().to_string(),
                x: num(&n, "x"),
                y: num(&n, "y"),
                anchor: n.attribute("text-anchor").unwrap_or("start").to_string(),
            }),
            "polyline" => d.polylines.push((colour(&n, "stroke"), points(&n))),
            "circle" => d
                .circles
                .push((colour(&n, "fill"), (num(&n, "cx"), num(&n, "cy")))),
            "polygon" => d.polygons.push((colour(&n, "fill"), points(&n))),
            _ => {}
        }
    }
    d
}

/// `#RRGGBB` of an sRGB triple (as the SVG writes colours).
pub fn hex(c: [u8; 3]) -> String {
    format!("#{:02X}{:02X}{:02X}", c[0], c[1], c[2])
}

/// A linear axis: pixel = offset + scale × value.
#[derive(Clone, Copy, Debug)]
pub struct Axis {
    pub offset: f64,
    pub scale: f64,
}

impl Axis {
    /// The pixel of a value.
    pub fn px(&self, v: f64) -> f64 {
        self.offset + self.scale * v
    }
}

/// The least-squares line through (value, pixel) pairs; asserts at least three ticks that lie
/// on it within a pixel (ticks are placed at whole pixels).
pub fn fit(ticks: &[(f64, f64)]) -> Axis {
    assert!(
        ticks.len() >= 3,
        "too few ticks to read the axis: {ticks:?}"
    );
    let n = ticks.len() as f64;
    let (mv, mp) = (
        ticks.iter().map(|t| t.0).sum::<f64>() / n,
        ticks.iter().map(|t| t.1).sum::<f64>() / n,
    );
    let cov: f64 = ticks.iter().map(|t| (t.0 - mv) * (t.1 - mp)).sum();
    let var: f64 = ticks.iter().map(|t| (t.0 - mv).powi(2)).sum();
    let scale = cov / var;
    let axis = Axis {
        offset: mp - scale * mv,
        scale,
    };
    for &(v, p) in ticks {
        assert!(
            (axis.px(v) - p).abs() <= 1.0,
            "tick {v} at {p}: off the axis {axis:?}"
        );
    }
    axis
}

impl Drawing {
    /// The time (x) axis of the panel whose tick labels lie in `x_range`: numeric labels centred
    /// under their tick.
    pub fn x_axis(&self, x_range: (f64, f64)) -> Axis {
        let ticks: Vec<(f64, f64)> = self
            .labels
            .iter()
            .filter(|l| l.anchor == "middle" && l.x >= x_range.0 && l.x < x_range.1)
            .filter_map(|l| Some((l.text.parse::<f64>().ok()?, l.x)))
            .collect();
        fit(&ticks)
    }

    /// The value (y) axis of the panel whose tick labels lie in `x_range`: numeric labels
    /// right-aligned beside their tick.
    pub fn y_axis(&self, x_range: (f64, f64)) -> Axis {
        let ticks: Vec<(f64, f64)> = self
            .labels
            .iter()
            .filter(|l| l.anchor == "end" && l.x >= x_range.0 && l.x < x_range.1)
            .filter_map(|l| Some((l.text.parse::<f64>().ok()?, l.y)))
            .collect();
        fit(&ticks)
    }

    /// The x of every vertical line segment of stroke `colour` within `x_range`, merged when
    /// within a pixel of each other (a dashed line is many segments), sorted.
    pub fn verticals(&self, colour: &str, x_range: (f64, f64)) -> Vec<f64> {
        let mut xs: Vec<f64> = self
            .polylines
            .iter()
            .filter(|(c, p)| c == colour && p.len() == 2 && p[0].0 == p[1].0 && p[0].1 != p[1].1)
            .map(|(_, p)| p[0].0)
            .filter(|x| *x >= x_range.0 && *x < x_range.1)
            .collect();
        xs.sort_by(f64::total_cmp);
        xs.dedup_by(|a, b| (*a - *b).abs() <= 1.0);
        xs
    }

    /// The texts, trimmed.
    pub fn texts(&self) -> Vec<&str> {
        self.labels.iter().map(|l| l.text.as_str()).collect()
    }
}
