//! One fuzz input as several named files, for the formats that need more
//! than one (a detached NRRD, a raw volume and its sidecar, an image
//! stack, a DICOM series, a store): entries of `[name length: u8][name]
//! [data length: u32 LE][data]` back to back. Decoding never fails: names
//! keep only `[A-Za-z0-9._-]` (no path can leave the case's directory), a
//! length past the end takes the rest, and repeated names keep the last.
//! Shared by the fuzz targets and the suite's seed writer
//! (`tests/tests/fuzz.rs` includes this file).

/// Packs named files into one input.
pub fn pack(files: &[(&str, &[u8])]) -> Vec<u8> {
    let mut out = Vec::new();
    for (name, data) in files {
        let name = &name.as_bytes()[..name.len().min(255)];
        out.push(name.len() as u8);
        out.extend_from_slice(name);
        out.extend_from_slice(&(data.len() as u32).to_le_bytes());
        out.extend_from_slice(data);
    }
    out
}

/// The named files of an input (see the module note).
pub fn unpack(mut bytes: &[u8]) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = Vec::new();
    while let Some((&n, rest)) = bytes.split_first() {
        let n = (n as usize).min(rest.len());
        let (raw_name, rest) = rest.split_at(n);
        let (len, rest) = match rest.get(..4) {
            Some(l) => (
                u32::from_le_bytes([l[0], l[1], l[2], l[3]]) as usize,
                &rest[4..],
            ),
            None => (rest.len(), &rest[rest.len()..]),
        };
        let len = len.min(rest.len());
        let (data, rest) = rest.split_at(len);
        let name = clean(raw_name, out.len());
        out.retain(|(m, _)| *m != name);
        out.push((name, data.to_vec()));
        bytes = rest;
    }
    out
}

/// A file name from fuzz bytes: safe characters only, never empty, never
/// `.` or `..`, at most 64 characters.
fn clean(raw: &[u8], index: usize) -> String {
    let s: String = raw
        .iter()
        .map(|&b| b as char)
        .filter(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
        .take(64)
        .collect();
    let s = s.trim_start_matches('.').to_string();
    if s.is_empty() {
        format!("f{index}")
    } else {
        s
    }
}
