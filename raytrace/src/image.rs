//! RGBA32F images with metadata, EXR and PNG writers, and the comparison
//! metrics the GPU-vs-CPU tests use.
//!
//! Pixels hold premultiplied colour and opacity. Files are written to a
//! temporary name in the target directory and renamed into place, so a
//! failure never leaves a half-written image behind.

use crate::{Error, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Key-value metadata stored as EXR string attributes named `flexblock/KEY`
/// (camera, step, transfer function, effects, GPU time, device, …).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImageMetadata {
    pub entries: BTreeMap<String, String>,
}

impl ImageMetadata {
    /// Sets `key` to `value` (any `Display`).
    pub fn set(&mut self, key: &str, value: impl std::fmt::Display) -> &mut Self {
        self.entries.insert(key.to_string(), value.to_string());
        self
    }
    /// The value of `key`, if set.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.entries.get(key).map(String::as_str)
    }
}

/// A `width × height` RGBA32F image, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<[f32; 4]>,
    pub metadata: ImageMetadata,
}

const ATTR_PREFIX: &str = "flexblock/";

impl Image {
    /// A transparent black image.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            pixels: vec![[0.0; 4]; width as usize * height as usize],
            metadata: ImageMetadata::default(),
        }
    }

    /// Pixel `(x, y)`.
    pub fn pixel(&self, x: u32, y: u32) -> [f32; 4] {
        self.pixels[y as usize * self.width as usize + x as usize]
    }

    /// True when some channel of some pixel is NaN.
    pub fn has_nan(&self) -> bool {
        self.pixels.iter().flatten().any(|c| c.is_nan())
    }

    /// Writes an RGBA32F EXR with the metadata as string attributes.
    pub fn write_exr(&self, path: &Path) -> Result<()> {
        atomic_write(path, |tmp| self.write_exr_to(tmp))
    }

    fn write_exr_to(&self, path: &Path) -> Result<()> {
        use exr::prelude::{
            AttributeValue, Encoding, Layer, LayerAttributes, SpecificChannels, Text, Vec2,
            WritableImage,
        };
        let w = self.width as usize;
        let pixels = &self.pixels;
        let mut attrs = LayerAttributes::named("rgba");
        attrs.software_name = Text::new_or_none("flexblock");
        for (k, v) in &self.metadata.entries {
            let key = Text::new_or_none(format!("{ATTR_PREFIX}{k}"));
            let val = Text::new_or_none(v.replace(|c: char| !c.is_ascii(), "?"));
            if let (Some(key), Some(val)) = (key, val) {
                attrs.other.insert(key, AttributeValue::Text(val));
            }
        }
        let layer = Layer::new(
            (w, self.height as usize),
            attrs,
            Encoding::FAST_LOSSLESS,
            SpecificChannels::rgba(|p: Vec2<usize>| {
                let [r, g, b, a] = pixels[p.y() * w + p.x()];
                (r, g, b, a)
            }),
        );
        exr::prelude::Image::from_layer(layer)
            .write()
            .to_file(path)
            .map_err(|e| Error::file(path, e))
    }

    /// Reads an RGBA EXR (as written by [`Image::write_exr`]) with metadata.
    pub fn read_exr(path: &Path) -> Result<Self> {
        use exr::prelude::{read_first_rgba_layer_from_file, AttributeValue};
        let img = read_first_rgba_layer_from_file(
            path,
            |res, _| (res.width(), vec![[0.0f32; 4]; res.width() * res.height()]),
            |(w, px): &mut (usize, Vec<[f32; 4]>), p, (r, g, b, a): (f32, f32, f32, f32)| {
                px[p.y() * *w + p.x()] = [r, g, b, a];
            },
        )
        .map_err(|e| Error::file(path, e))?;
        let size = img.layer_data.size;
        let mut metadata = ImageMetadata::default();
        for (k, v) in &img.layer_data.attributes.other {
            let key = k.to_string();
            if let (Some(name), AttributeValue::Text(t)) = (key.strip_prefix(ATTR_PREFIX), v) {
                metadata.set(name, t);
            }
        }
        Ok(Image {
            width: size.width() as u32,
            height: size.height() as u32,
            pixels: img.layer_data.channel_data.pixels.1,
            metadata,
        })
    }

    /// Writes an 8-bit RGB PNG preview: the premultiplied colour composited
    /// over `background`, clamped, sRGB-encoded.
    pub fn write_png(&self, path: &Path, background: [f32; 3]) -> Result<()> {
        let bytes = self.to_rgb8(background);
        atomic_write(path, |tmp| {
            image::save_buffer_with_format(
                tmp,
                &bytes,
                self.width,
                self.height,
                image::ColorType::Rgb8,
                image::ImageFormat::Png,
            )
            .map_err(|e| Error::file(tmp, e))
        })
    }

    /// The PNG preview's texels, row-major RGB: the premultiplied colour
    /// composited over `background`, clamped, sRGB-encoded (the viewer
    /// shows the same bytes).
    pub fn to_rgb8(&self, background: [f32; 3]) -> Vec<u8> {
        let mut bytes = Vec::with_capacity(self.pixels.len() * 3);
        for p in &self.pixels {
            let a = if p[3].is_finite() {
                p[3].clamp(0.0, 1.0)
            } else {
                0.0
            };
            for c in 0..3 {
                let v = p[c] + (1.0 - a) * background[c];
                bytes.push(to_srgb8(v));
            }
        }
        bytes
    }

    /// Writes `exr_path` and a PNG preview beside it (same stem), both or
    /// neither. Returns the PNG's path.
    pub fn save(&self, exr_path: &Path, background: [f32; 3]) -> Result<PathBuf> {
        let png = exr_path.with_extension("png");
        self.write_exr(exr_path)?;
        if let Err(e) = self.write_png(&png, background) {
            let _ = std::fs::remove_file(exr_path);
            return Err(e);
        }
        Ok(png)
    }

    /// Root-mean-square and maximum absolute difference over all channels.
    /// Fails when the sizes differ.
    pub fn compare(&self, other: &Image) -> Result<(f64, f64)> {
        if (self.width, self.height) != (other.width, other.height) {
            return Err(Error::invalid(
                "image comparison",
                format!(
                    "sizes differ: {}x{} vs {}x{}",
                    self.width, self.height, other.width, other.height
                ),
            ));
        }
        let (mut sum, mut max) = (0.0f64, 0.0f64);
        for (a, b) in self.pixels.iter().zip(&other.pixels) {
            for c in 0..4 {
                let d = f64::from(a[c] - b[c]).abs();
                let d = if d.is_nan() { f64::INFINITY } else { d };
                sum += d * d;
                max = max.max(d);
            }
        }
        let n = (self.pixels.len() * 4).max(1) as f64;
        Ok(((sum / n).sqrt(), max))
    }

    /// `|self − other|` per channel, alpha forced to 1, for failure reports.
    pub fn difference(&self, other: &Image) -> Image {
        let mut d = Image::new(self.width, self.height);
        for (o, (a, b)) in d
            .pixels
            .iter_mut()
            .zip(self.pixels.iter().zip(&other.pixels))
        {
            *o = [
                (a[0] - b[0]).abs(),
                (a[1] - b[1]).abs(),
                (a[2] - b[2]).abs(),
                1.0,
            ];
        }
        d
    }
}

fn to_srgb8(linear: f32) -> u8 {
    let v = if linear.is_finite() {
        linear.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let s = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

/// Runs `write` on a temporary path beside `path`, then renames it into
/// place; on any failure the temporary file is removed.
fn atomic_write(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| Error::file(path, "not a file path"))?
        .to_string_lossy();
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !dir.is_dir() {
        return Err(Error::file(
            path,
            format!("directory {} does not exist", dir.display()),
        ));
    }
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result =
        write(&tmp).and_then(|()| std::fs::rename(&tmp, path).map_err(|e| Error::file(path, e)));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Image {
        let mut img = Image::new(3, 2);
        for (i, p) in img.pixels.iter_mut().enumerate() {
            let f = i as f32 / 6.0;
            *p = [f * 0.5, f * 0.25, 0.1, f];
        }
        img.metadata
            .set("camera", "orthographic eye=0,0,1")
            .set("gpu_ms", 1.25);
        img
    }

    #[test]
    fn exr_round_trip_keeps_pixels_and_metadata() {
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("a.exr");
        let img = sample();
        let png = img.save(&path, [0.0; 3]).expect("save");
        assert!(png.exists());
        let back = Image::read_exr(&path).expect("read");
        assert_eq!(back.pixels, img.pixels);
        assert_eq!(back.metadata.get("camera"), Some("orthographic eye=0,0,1"));
        assert_eq!(back.metadata.get("gpu_ms"), Some("1.25"));
        // Nothing else (no temporary files) is left in the directory.
        assert_eq!(std::fs::read_dir(dir.path()).expect("ls").count(), 2);
    }

    #[test]
    fn unwritable_path_is_an_error_and_leaves_nothing() {
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("missing-dir").join("a.exr");
        let err = sample().save(&path, [0.0; 3]).expect_err("no dir");
        assert!(err.to_string().contains("does not exist"), "{err}");
        assert_eq!(std::fs::read_dir(dir.path()).expect("ls").count(), 0);
    }

    #[test]
    fn compare_reports_rmse_and_max() {
        let a = sample();
        let mut b = a.clone();
        b.pixels[0][0] += 0.5;
        let (rmse, max) = a.compare(&b).expect("same size");
        assert!((max - 0.5).abs() < 1e-6);
        assert!((rmse - (0.25f64 / 24.0).sqrt()).abs() < 1e-6);
        b.pixels[1][1] = f32::NAN;
        assert!(a.compare(&b).expect("same size").1.is_infinite());
    }
}
