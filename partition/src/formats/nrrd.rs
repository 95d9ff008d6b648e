//! NRRD (`.nrrd` with attached data, `.nhdr` with a detached data file):
//! 3-D scalar volumes (or 4-D with 3 or 4 `uchar` channels first), raw or
//! gzip encoding, either endianness, `spacings` or `space directions`.

use super::stream::{Compression, Stream};
use crate::source::decode;
use crate::{Endian, Error, Result, SliceSource, VoxelData, VoxelType};
use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

/// A NRRD volume.
#[derive(Debug)]
pub struct NrrdSource {
    path: PathBuf,
    stream: Stream,
    dims: [u32; 3],
    spacing: [f32; 3],
    voxel: VoxelType,
    endian: Endian,
    skip: u64,
    buf: Vec<u8>,
    /// The data are in another file (`data file:`): its errors name the
    /// header too.
    detached: bool,
}

/// An error about a detached data file, naming the header that points to
/// it as well.
fn of_header(header: &Path, detached: bool) -> impl Fn(Error) -> Error + '_ {
    move |e| {
        if detached {
            Error::Invalid(format!("{}: {e}", header.display()))
        } else {
            e
        }
    }
}

impl NrrdSource {
    /// Opens and validates the header.
    pub fn open(path: &Path) -> Result<Self> {
        let bad = |what: String| Error::Invalid(format!("{}: {what}", path.display()));
        let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let mut r = BufReader::new(f);
        let mut header_len = 0u64;
        let mut line = String::new();
        let mut fields = HashMap::new();
        let mut first = true;
        loop {
            line.clear();
            let n = r.read_line(&mut line).map_err(|e| Error::io(path, e))?;
            header_len += n as u64;
            if first {
                if !line.starts_with("NRRD000") {
                    return Err(bad("not a NRRD file (no NRRD000x magic)".into()));
                }
                first = false;
                continue;
            }
            let t = line.trim_end_matches(['\n', '\r']);
            if n == 0 || t.is_empty() {
                break;
            }
            if t.starts_with('#') {
                continue;
            }
            if let Some((k, v)) = t.split_once(':') {
                fields.insert(
                    k.trim().to_ascii_lowercase(),
                    v.trim_start_matches('=').trim().to_string(),
                );
            }
        }
        let get = |k: &str| fields.get(k).map(String::as_str);
        let ty = get("type").ok_or_else(|| bad("header field `type` is missing".into()))?;
        let scalar = match ty {
            "uchar" | "unsigned char" | "uint8" | "uint8_t" => VoxelType::U8,
            "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => {
                VoxelType::I16
            }
            "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => {
                VoxelType::U16
            }
            "float" => VoxelType::F32,
            other => {
                return Err(bad(format!(
                    "field `type`: `{other}` is not supported (uchar, short, ushort, float)"
                )))
            }
        };
        let sizes: Vec<u32> = get("sizes")
            .ok_or_else(|| bad("header field `sizes` is missing".into()))?
            .split_whitespace()
            .map(|s| s.parse::<u32>().ok().filter(|&v| v > 0))
            .collect::<Option<_>>()
            .ok_or_else(|| bad("field `sizes`: expected positive whole numbers".into()))?;
        let (voxel, dims, space_axes) = match (sizes.as_slice(), scalar) {
            ([x, y, z], t) => (t, [*x, *y, *z], 0),
            ([3, x, y, z], VoxelType::U8) => (VoxelType::Rgb8, [*x, *y, *z], 1),
            ([4, x, y, z], VoxelType::U8) => (VoxelType::Rgba8, [*x, *y, *z], 1),
            _ => {
                return Err(bad(format!(
                "field `sizes`: {sizes:?}: only 3-D volumes (or 3/4 uchar channels + 3-D) are read"
            )))
            }
        };
        let endian = match get("endian") {
            None | Some("little") => Endian::Little,
            Some("big") => Endian::Big,
            Some(other) => return Err(bad(format!("field `endian`: `{other}`"))),
        };
        let compression = match get("encoding") {
            Some("raw") => Compression::None,
            Some("gzip") | Some("gz") => Compression::Gzip,
            Some(other) => {
                return Err(bad(format!(
                    "field `encoding`: `{other}` is not supported (raw, gzip)"
                )))
            }
            None => return Err(bad("header field `encoding` is missing".into())),
        };
        let spacing = spacing_of(&fields, space_axes).map_err(&bad)?;
        let skip = match get("byte skip") {
            None => 0,
            Some(v) => v
                .parse::<u64>()
                .map_err(|_| bad(format!("field `byte skip`: `{v}` (-1 is not supported)")))?,
        };
        let (data, start) = match get("data file").or(get("datafile")) {
            Some(file) => (path.parent().unwrap_or(Path::new(".")).join(file), 0),
            None => (path.to_path_buf(), header_len),
        };
        let detached = data != path;
        let named = of_header(path, detached);
        // `line skip`: whole lines before the data (raw data only; for
        // gzip the lines would be in the compressed file).
        let start = match get("line skip") {
            None | Some("0") => start,
            Some(v) => {
                let lines: u64 = v
                    .parse()
                    .map_err(|_| bad(format!("field `line skip`: `{v}` is not a whole number")))?;
                if compression != Compression::None {
                    return Err(bad(
                        "field `line skip` with gzip encoding is not supported".into()
                    ));
                }
                start + skip_lines(&data, start, lines).map_err(&named)?
            }
        };
        let stream = Stream::open_at(&data, compression, start).map_err(&named)?;
        let claimed = dims
            .iter()
            .try_fold(voxel.bytes() as u64, |a, &d| a.checked_mul(u64::from(d)))
            .and_then(|b| b.checked_add(skip))
            .ok_or_else(|| bad(format!("field `sizes`: {sizes:?} overflows a byte count")))?;
        stream
            .check_claim(
                claimed,
                &format!("the header (sizes {sizes:?}, type {ty}, byte skip {skip})"),
            )
            .map_err(&named)?;
        Ok(Self {
            path: path.to_path_buf(),
            stream,
            dims,
            spacing,
            voxel,
            endian,
            skip,
            buf: Vec::new(),
            detached,
        })
    }
}

/// Bytes of the first `lines` lines of `path` from offset `start`.
fn skip_lines(path: &Path, start: u64, lines: u64) -> Result<u64> {
    use std::io::{Seek, SeekFrom};
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    f.seek(SeekFrom::Start(start))
        .map_err(|e| Error::io(path, e))?;
    let mut r = BufReader::new(f);
    let mut skipped = 0u64;
    let mut buf = Vec::new();
    for i in 0..lines {
        buf.clear();
        let n = r
            .read_until(b'\n', &mut buf)
            .map_err(|e| Error::io(path, e))?;
        if n == 0 {
            return Err(Error::Invalid(format!(
                "{}: `line skip` {lines}: the data ends after {i} lines",
                path.display()
            )));
        }
        skipped += n as u64;
    }
    Ok(skipped)
}

fn spacing_of(
    fields: &HashMap<String, String>,
    skip_axes: usize,
) -> std::result::Result<[f32; 3], String> {
    if let Some(v) = fields.get("spacings") {
        let s: Vec<f32> = v
            .split_whitespace()
            .skip(skip_axes)
            .map(|x| x.parse().unwrap_or(f32::NAN))
            .collect();
        if s.len() == 3 && s.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Ok([s[0], s[1], s[2]]);
        }
        if s.len() == 3 && s.iter().all(|v| v.is_nan()) {
            return Ok([1.0; 3]);
        }
        return Err(format!("field `spacings`: `{v}`"));
    }
    if let Some(v) = fields.get("space directions") {
        let vecs: Vec<&str> = v.split_whitespace().filter(|t| *t != "none").collect();
        if vecs.len() != 3 {
            return Err(format!("field `space directions`: `{v}`"));
        }
        let mut out = [1.0f32; 3];
        for (a, t) in vecs.iter().enumerate() {
            let comps: Vec<f32> = t
                .trim_matches(['(', ')'])
                .split(',')
                .map(|c| c.trim().parse().unwrap_or(f32::NAN))
                .collect();
            let len = comps.iter().map(|c| c * c).sum::<f32>().sqrt();
            if !(len.is_finite() && len > 0.0) {
                return Err(format!("field `space directions`: `{t}`"));
            }
            out[a] = len;
        }
        return Ok(out);
    }
    Ok([1.0; 3])
}

impl SliceSource for NrrdSource {
    fn dims(&self) -> [u32; 3] {
        self.dims
    }
    fn voxel_type(&self) -> VoxelType {
        self.voxel
    }
    fn spacing(&self) -> [f32; 3] {
        self.spacing
    }
    fn describe(&self) -> String {
        self.path.display().to_string()
    }
    fn read_slice(&mut self, z: u32) -> Result<VoxelData> {
        crate::source::check_slice(z, self.dims[2])?;
        let n = self.dims[0] as u64 * self.dims[1] as u64 * self.voxel.bytes() as u64;
        self.buf.resize(n as usize, 0);
        self.stream
            .read_at(self.skip + u64::from(z) * n, &mut self.buf)
            .map_err(of_header(&self.path, self.detached))?;
        Ok(decode(&self.buf, self.voxel, self.endian))
    }
}
