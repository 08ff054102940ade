//! False-colour previews with legends: a turbo colour map for values, fixed colours for mask
//! reasons, and labels drawn with an 8×8 bitmap font (font8x8).

use font8x8::UnicodeFonts;

use crate::decode::params::{DecodeOutput, MASK_REASONS};

/// Colours of the mask reasons (index = reason code); valid pixels take the colour map.
pub const REASON_COLOURS: [[u8; 3]; 8] = [
    [255, 255, 255],
    [0, 0, 0],
    [255, 0, 255],
    [128, 64, 0],
    [255, 255, 0],
    [0, 128, 128],
    [255, 0, 0],
    [0, 64, 255],
];

/// Turbo colour map (Google, polynomial approximation), `t` in [0, 1].
pub fn turbo(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0) as f64;
    let r = 0.13572138
        + t * (4.61539260
            + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
    let g = 0.09140261
        + t * (2.19418839
            + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
    let b = 0.10667330
        + t * (12.64194608
            + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
    [
        (r.clamp(0.0, 1.0) * 255.0) as u8,
        (g.clamp(0.0, 1.0) * 255.0) as u8,
        (b.clamp(0.0, 1.0) * 255.0) as u8,
    ]
}

/// An RGB canvas.
pub struct Canvas {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Pixels, three bytes each, row by row.
    pub rgb: Vec<u8>,
}

impl Canvas {
    /// A canvas filled with `bg`.
    pub fn new(width: u32, height: u32, bg: [u8; 3]) -> Self {
        let mut rgb = Vec::with_capacity((width * height * 3) as usize);
        for _ in 0..width * height {
            rgb.extend_from_slice(&bg);
        }
        Canvas { width, height, rgb }
    }

    /// Sets one pixel (ignored outside).
    pub fn put(&mut self, x: u32, y: u32, c: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = ((y * self.width + x) * 3) as usize;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Fills a rectangle.
    pub fn rect(&mut self, x: u32, y: u32, w: u32, h: u32, c: [u8; 3]) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.put(xx, yy, c);
            }
        }
    }

    /// Draws `text` with its top-left corner at (x, y), 8 px per character.
    pub fn text(&mut self, x: u32, y: u32, text: &str, c: [u8; 3]) {
        for (k, ch) in text.chars().enumerate() {
            if let Some(glyph) = font8x8::BASIC_FONTS.get(ch) {
                for (row, bits) in glyph.iter().enumerate() {
                    for col in 0..8 {
                        if bits & (1 << col) != 0 {
                            self.put(x + 8 * k as u32 + col, y + row as u32, c);
                        }
                    }
                }
            }
        }
    }
}

/// Renders `values` (row-major `width × height`, NaN = no value) in false colour over
/// `[lo, hi]`, masked pixels in their reason colour, downscaled to at most 1024 px wide, with
/// a colour bar labelled `label` and the mask legend below.
pub fn false_colour(
    values: &[f32],
    mask: &[u8],
    width: u32,
    height: u32,
    lo: f32,
    hi: f32,
    label: &str,
) -> Canvas {
    false_colour_with(values, mask, width, height, lo, hi, label, &MASK_REASONS)
}

/// [`false_colour`] with another stage's mask reasons (code, name) in the legend; codes index
/// [`REASON_COLOURS`] (at most 7).
#[expect(
    clippy::too_many_arguments,
    reason = "a map, its mask, its size, its range and two labels"
)]
pub fn false_colour_with(
    values: &[f32],
    mask: &[u8],
    width: u32,
    height: u32,
    lo: f32,
    hi: f32,
    label: &str,
    reasons: &[(u8, &str)],
) -> Canvas {
    let scale = (width.div_ceil(1024)).max(1);
    let (pw, ph) = (width / scale, height / scale);
    let legend_h = 96;
    let cw = pw.max(480);
    let mut canvas = Canvas::new(cw, ph + legend_h, [32, 32, 32]);
    let span = if hi > lo { hi - lo } else { 1.0 };
    for y in 0..ph {
        for x in 0..pw {
            let i = ((y * scale) * width + x * scale) as usize;
            let c = if mask[i] != 0 || !values[i].is_finite() {
                REASON_COLOURS[(mask[i] as usize).min(7)]
            } else {
                turbo((values[i] - lo) / span)
            };
            canvas.put(x, y, c);
        }
    }
    let bar_w = cw - 160;
    for x in 0..bar_w {
        let c = turbo(x as f32 / (bar_w - 1) as f32);
        canvas.rect(80 + x, ph + 8, 1, 14, c);
    }
    let white = [255, 255, 255];
    canvas.text(4, ph + 11, &format!("{lo:.1}"), white);
    canvas.text(84 + bar_w, ph + 11, &format!("{hi:.1}"), white);
    canvas.text(80, ph + 26, label, white);
    let mut x = 4;
    let mut y = ph + 46;
    for &(code, name) in reasons.iter().skip(1) {
        let w = 20 + 8 * name.len() as u32 + 12;
        if x + w > cw {
            x = 4;
            y += 20;
        }
        canvas.rect(x, y, 14, 14, REASON_COLOURS[(code as usize).min(7)]);
        canvas.text(x + 18, y + 3, name, white);
        x += w;
    }
    canvas
}

/// The preview of a decode: the first axis's coordinate map with the mask legend.
pub fn decode_preview(out: &DecodeOutput) -> (u32, u32, Vec<u8>) {
    let maps = &out.axes[0];
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for (i, &v) in maps.coord_px.iter().enumerate() {
        if out.mask[i] == 0 && v.is_finite() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    let label = format!("projector {} coordinate (px)", maps.axis.name());
    let c = false_colour(
        &maps.coord_px,
        &out.mask,
        out.width,
        out.height,
        lo,
        hi,
        &label,
    );
    (c.width, c.height, c.rgb)
}
