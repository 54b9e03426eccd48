//! The TrueType font plots label their axes with: DejaVu Sans from the
//! system (Debian package fonts-dejavu-core) or the file `HANDFUL_FONT`
//! names. Found once per process; every crate that draws shares it, and
//! registers it with plotters through [`ensure_font`] (feature `plot`).

use std::sync::OnceLock;

const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// The font file's bytes; the error says where it looked.
pub fn system_font() -> Result<&'static [u8], String> {
    static FONT: OnceLock<Result<&'static [u8], String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let candidates: Vec<String> = std::env::var("HANDFUL_FONT")
            .into_iter()
            .chain(FONT_PATHS.iter().map(|s| s.to_string()))
            .collect();
        for path in &candidates {
            if let Ok(bytes) = std::fs::read(path) {
                return Ok(&*Box::leak(bytes.into_boxed_slice()));
            }
        }
        Err(format!(
            "no font for plot labels (looked at {}): install fonts-dejavu-core or set HANDFUL_FONT",
            candidates.join(", ")
        ))
    })
    .clone()
}

/// Registers [`system_font`] with plotters as its "sans-serif", once per
/// process; every plot calls it before drawing text.
#[cfg(feature = "plot")]
pub fn ensure_font() -> Result<(), String> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font(
                "sans-serif",
                plotters::style::FontStyle::Normal,
                system_font()?,
            )
            .map_err(|_| "the plot font is not a TrueType font".to_string())
        })
        .clone()
}
