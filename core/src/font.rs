//! The TrueType font plots label their axes with: DejaVu Sans from the
//! system (Debian package fonts-dejavu-core) or the file `HANDFUL_FONT`
//! names. Found once per process; every crate that draws shares it.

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
