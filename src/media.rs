//! Images pcr-gpu writes: PNG stills (replayed frames, `eval --views`) and looping animated GIFs
//! (`env-render`, evaluation videos), both written atomically.
use crate::{Error, Result};
use std::path::Path;

/// Writes height x width x 3 RGB as a PNG, atomically (a temporary file renamed over `path`).
pub fn write_png(path: &Path, hwc: &[u8], width: usize, height: usize) -> Result<()> {
    use mujoco_rs::renderer::png;
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, width as u32, height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc
            .write_header()
            .map_err(|e| Error::Env(format!("{}: {e}", path.display())))?;
        w.write_image_data(hwc)
            .map_err(|e| Error::Env(format!("{}: {e}", path.display())))?;
    }
    crate::atomic::write_atomic(path, &bytes)
        .map_err(|e| Error::Env(format!("{}: {e}", path.display())))
}

/// An animated GIF of RGB frames (the `gif` crate), looping, with one fixed 3-3-2 palette of 256
/// colours so frames need no per-frame quantisation.
pub struct Gif {
    enc: gif::Encoder<Vec<u8>>,
    width: usize,
    height: usize,
    delay_cs: u16,
    idx: Vec<u8>,
}

/// The 3-3-2 palette: index `rrrgggbb`.
fn palette_332() -> Vec<u8> {
    (0..256u32)
        .flat_map(|i| {
            let (r, g, b) = (i >> 5, (i >> 2) & 7, i & 3);
            [
                (r * 255 / 7) as u8,
                (g * 255 / 7) as u8,
                (b * 255 / 3) as u8,
            ]
        })
        .collect()
}

impl Gif {
    /// Frames of `width` x `height`, each shown `delay_cs` hundredths of a second, looping.
    pub fn new(width: usize, height: usize, delay_cs: u16) -> Result<Gif> {
        let err = |e: gif::EncodingError| Error::Env(format!("GIF encoder: {e}"));
        let mut enc = gif::Encoder::new(Vec::new(), width as u16, height as u16, &palette_332())
            .map_err(err)?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(err)?;
        Ok(Gif {
            enc,
            width,
            height,
            delay_cs,
            idx: vec![0; width * height],
        })
    }

    /// The delay of a frame `dt` seconds long, in hundredths (at least 2: viewers slow faster
    /// GIFs down).
    pub fn delay_for(dt: f64) -> u16 {
        ((dt * 100.0).round() as u16).max(2)
    }

    /// Appends a height x width x 3 RGB frame.
    pub fn push_hwc(&mut self, hwc: &[u8]) -> Result<()> {
        assert_eq!(hwc.len(), 3 * self.width * self.height, "GIF frame size");
        for (i, px) in self.idx.iter_mut().zip(hwc.chunks_exact(3)) {
            *i = (px[0] >> 5) << 5 | (px[1] >> 5) << 2 | px[2] >> 6;
        }
        let frame = gif::Frame {
            width: self.width as u16,
            height: self.height as u16,
            delay: self.delay_cs,
            buffer: std::borrow::Cow::Borrowed(&self.idx),
            ..gif::Frame::default()
        };
        self.enc
            .write_frame(&frame)
            .map_err(|e| Error::Env(format!("GIF encoder: {e}")))
    }

    /// The finished file.
    pub fn finish(self) -> Result<Vec<u8>> {
        self.enc
            .into_inner()
            .map_err(|e| Error::Env(format!("GIF encoder: {e}")))
    }
}
