//! INRIA 3DGS PLY files: read and write.
//!
//! Layout (as INRIA's `save_ply` / `construct_list_of_attributes`, and gsplat's exporter):
//! `format binary_little_endian 1.0`, one element `vertex` with float properties
//! `x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 f_rest_0 .. f_rest_{3(K-1)-1} opacity scale_0 scale_1
//! scale_2 rot_0 rot_1 rot_2 rot_3`, `K = (deg + 1)^2`. In the file `f_rest` is channel-major:
//! `f_rest_{c (K-1) + k}` is channel `c`, coefficient `k`; [`Gaussians::sh_rest`] is
//! coefficient-major with rgb innermost, and this module converts. `opacity` is the logit,
//! `scale_*` the natural-log scales, `rot_*` the quaternion `(w, x, y, z)`; normals are written
//! as 0 and ignored on reading.
//!
//! Reading: the header is parsed with `ply-rs` (after a bounded pre-scan that rejects what
//! would make it panic or silently merge names); the body is decoded here by property offsets.
//! Properties may come in any order and with any scalar type (converted to `f32` by value, so
//! a `uchar` 200 reads as 200.0); extra vertex properties are ignored; other elements before
//! `vertex` are skipped (list properties included) and elements after it are not read. The SH
//! degree follows from the number of `f_rest_*` properties (0, 9, 24, 45). Every value read
//! must be finite. Sizes from the header are checked against the file before allocating, and
//! the body is decoded in bounded chunks, so a lying header cannot exhaust memory.
//!
//! Writing goes to a temporary name next to the target, is synced, then renamed.

use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Cursor, Read, Write};
use std::path::Path;

use ply_rs::parser::Parser;
use ply_rs::ply::{
    Addable, DefaultElement, ElementDef, Encoding, Header, PropertyDef, PropertyType, ScalarType,
};
use ply_rs::writer::Writer;
use thiserror::Error;

use crate::gaussians::{sh_rest_coeffs, Gaussians, GaussiansError, MAX_SH_DEGREE};
use crate::output::tmp_path;

/// The longest header accepted (bytes up to and including `end_header`).
pub const MAX_HEADER_BYTES: usize = 1 << 20;
/// Body bytes decoded per chunk.
const CHUNK_BYTES: usize = 16 << 20;
/// Name used in errors by [`write_ply_to`], which has no file name.
const STREAM_NAME: &str = "<PLY stream>";

#[derive(Debug, Error)]
pub enum PlyError {
    #[error("{path}: {cause}")]
    Io { path: String, cause: io::Error },
    #[error("{path}: not a PLY file ({detail})")]
    NotPly { path: String, detail: String },
    #[error("{path}: bad PLY header: {detail}")]
    Header { path: String, detail: String },
    #[error("{path}: PLY encoding `{encoding}` is not supported: binary_little_endian required")]
    Encoding { path: String, encoding: String },
    #[error("{path}: the PLY has no `vertex` element")]
    NoVertex { path: String },
    #[error("{path}: vertex property `{property}` is missing")]
    MissingProperty { path: String, property: String },
    #[error("{path}: {problem}")]
    Property { path: String, problem: String },
    #[error(
        "{path}: {count} `f_rest_*` properties; expected 0, 9, 24 or 45 (SH degree 0 to {MAX_SH_DEGREE})"
    )]
    ShRestCount { path: String, count: usize },
    #[error(
        "{path}: the header claims {count} vertices ({expected} bytes) but the file holds only {available} bytes for them"
    )]
    TooLarge { path: String, count: usize, expected: u128, available: u128 },
    #[error("{path}: truncated {what}: expected {expected} bytes, found {found}")]
    Truncated { path: String, what: String, expected: u128, found: u128 },
    #[error("{path}: vertex {index}: property `{property}` = {value:?} is not a finite f32")]
    NonFinite { path: String, index: usize, property: String, value: f64 },
    #[error("{path}: cannot write these Gaussians: {cause}")]
    Invalid { path: String, cause: GaussiansError },
}

/// The vertex property names in INRIA's order for SH `degree` (what [`write_ply`] writes).
pub fn attribute_names(degree: u32) -> Vec<String> {
    let mut names: Vec<String> = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    names.extend((0..3 * sh_rest_coeffs(degree)).map(|i| format!("f_rest_{i}")));
    names.extend(
        ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"].map(String::from),
    );
    names
}

/// The properties read, in decode-slot order: the attribute names without the normals.
fn required_names(degree: u32) -> Vec<String> {
    attribute_names(degree).into_iter().filter(|n| !matches!(n.as_str(), "nx" | "ny" | "nz")).collect()
}

/// Reads an INRIA 3DGS PLY file.
pub fn read_ply(path: &Path) -> Result<Gaussians, PlyError> {
    let name = path.display().to_string();
    let io_err = |source| PlyError::Io { path: name.clone(), cause: source };
    let file = File::open(path).map_err(io_err)?;
    let len = file.metadata().map_err(io_err)?.len();
    read_impl(BufReader::with_capacity(1 << 20, file), &name, Some(len))
}

/// Reads an INRIA 3DGS PLY from any reader; `name` names the source in errors. The total size
/// is unknown here, so a header that claims too many vertices is caught as a truncated body
/// (memory use stays bounded by what the reader actually delivers).
pub fn read_ply_from<R: Read>(reader: R, name: &str) -> Result<Gaussians, PlyError> {
    read_impl(BufReader::with_capacity(1 << 20, reader), name, None)
}

/// Writes `g` as an INRIA 3DGS PLY file, atomically (temporary name, sync, rename).
pub fn write_ply(path: &Path, g: &Gaussians) -> Result<(), PlyError> {
    let name = path.display().to_string();
    let io_err = |source| PlyError::Io { path: name.clone(), cause: source };
    g.validate().map_err(|source| PlyError::Invalid { path: name.clone(), cause: source })?;
    let tmp = tmp_path(path);
    let result = (|| {
        let file = File::create(&tmp).map_err(io_err)?;
        let mut w = BufWriter::with_capacity(1 << 20, file);
        write_body(&mut w, g, &name)?;
        let file = w.into_inner().map_err(|e| io_err(e.into_error()))?;
        file.sync_all().map_err(io_err)?;
        drop(file);
        std::fs::rename(&tmp, path).map_err(io_err)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes `g` as an INRIA 3DGS PLY to any writer (header and body; the writer is flushed).
pub fn write_ply_to<W: Write>(mut writer: W, g: &Gaussians) -> Result<(), PlyError> {
    g.validate().map_err(|source| PlyError::Invalid { path: STREAM_NAME.into(), cause: source })?;
    write_body(&mut writer, g, STREAM_NAME)?;
    writer.flush().map_err(|source| PlyError::Io { path: STREAM_NAME.into(), cause: source })
}

/// Header and body of a validated model.
fn write_body<W: Write>(w: &mut W, g: &Gaussians, name: &str) -> Result<(), PlyError> {
    let io_err = |source| PlyError::Io { path: name.into(), cause: source };
    let names = attribute_names(g.sh_degree);
    let mut header = Header::new();
    header.encoding = Encoding::BinaryLittleEndian;
    let mut vertex = ElementDef::new("vertex".into());
    vertex.count = g.len();
    for n in &names {
        vertex.properties.add(PropertyDef::new(n.clone(), PropertyType::Scalar(ScalarType::Float)));
    }
    header.elements.add(vertex);
    // ply-rs writes with `write` (not `write_all`): collect the header in memory first.
    let mut text = Vec::new();
    Writer::<DefaultElement>::new().write_header(&mut text, &header).map_err(io_err)?;
    w.write_all(&text).map_err(io_err)?;

    let k = g.rest_coeffs();
    let per_vertex = names.len() * 4;
    let chunk = (CHUNK_BYTES / per_vertex).max(1);
    let mut buf = Vec::with_capacity(chunk.min(g.len()) * per_vertex);
    for start in (0..g.len()).step_by(chunk) {
        buf.clear();
        for i in start..(start + chunk).min(g.len()) {
            let mut put = |v: f32| buf.extend_from_slice(&v.to_le_bytes());
            g.means[i].into_iter().for_each(&mut put);
            [0.0f32; 3].into_iter().for_each(&mut put);
            g.sh_dc[i].into_iter().for_each(&mut put);
            let rest = g.sh_rest_of(i);
            for c in 0..3 {
                for j in 0..k {
                    put(rest[j * 3 + c]);
                }
            }
            put(g.opacity_logits[i]);
            g.log_scales[i].into_iter().for_each(&mut put);
            g.quats[i].into_iter().for_each(&mut put);
        }
        w.write_all(&buf).map_err(io_err)?;
    }
    Ok(())
}

/// A scalar type with its byte size; decoded little-endian to `f64`.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn of(t: &ScalarType) -> Scalar {
        match t {
            ScalarType::Char => Scalar::I8,
            ScalarType::UChar => Scalar::U8,
            ScalarType::Short => Scalar::I16,
            ScalarType::UShort => Scalar::U16,
            ScalarType::Int => Scalar::I32,
            ScalarType::UInt => Scalar::U32,
            ScalarType::Float => Scalar::F32,
            ScalarType::Double => Scalar::F64,
        }
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    /// Decodes the value at the start of `b` (at least `size()` bytes).
    #[inline]
    fn decode(self, b: &[u8]) -> f64 {
        match self {
            Scalar::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
            Scalar::I8 => f64::from(b[0] as i8),
            Scalar::U8 => f64::from(b[0]),
            Scalar::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Scalar::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Scalar::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        }
    }
}

/// Reads the header text (through the `end_header` line), bounded by [`MAX_HEADER_BYTES`],
/// and checks what `ply-rs` would otherwise panic on or silently accept: the magic line,
/// non-ASCII bytes, numbers that overflow, duplicate element or property names.
fn read_header_text<R: BufRead>(r: &mut R, name: &str) -> Result<Vec<u8>, PlyError> {
    let header_err = |detail: String| PlyError::Header { path: name.into(), detail };
    let io_err = |source| PlyError::Io { path: name.into(), cause: source };
    let mut text = Vec::new();
    let mut line = Vec::new();
    let mut names = HeaderNames::default();
    for line_no in 1.. {
        line.clear();
        // The magic line is short: do not read far into a file that is not a PLY.
        let limit = if line_no == 1 { 256 } else { (MAX_HEADER_BYTES - text.len()) as u64 };
        let n = r.by_ref().take(limit).read_until(b'\n', &mut line).map_err(io_err)?;
        let trimmed = line.trim_ascii();
        if line_no == 1 {
            check_magic_line(&line, name)?;
        }
        if n == 0 || (line.last() != Some(&b'\n') && trimmed != b"end_header") {
            return Err(header_err(if text.len() + n >= MAX_HEADER_BYTES {
                format!("no `end_header` within the first {MAX_HEADER_BYTES} bytes")
            } else {
                "the file ends before `end_header`".into()
            }));
        }
        text.extend_from_slice(&line);
        if names.check_line(line_no, trimmed).map_err(header_err)? == HeaderLine::End {
            return Ok(text);
        }
    }
    unreachable!("the line loop only ends by returning")
}

/// The first line of a PLY file (as read, newline included) must be `ply`.
fn check_magic_line(line: &[u8], name: &str) -> Result<(), PlyError> {
    if line.is_empty() {
        return Err(PlyError::NotPly { path: name.into(), detail: "the file is empty".into() });
    }
    if line.trim_ascii() != b"ply" {
        let shown: String = String::from_utf8_lossy(&line[..line.len().min(16)]).escape_debug().collect();
        return Err(PlyError::NotPly { path: name.into(), detail: format!("it starts with \"{shown}\", not the line \"ply\"") });
    }
    Ok(())
}

#[derive(PartialEq)]
enum HeaderLine {
    More,
    End,
}

/// The element names of a header so far and the property names of its last element: a name
/// declared twice is refused.
#[derive(Default)]
struct HeaderNames {
    elements: Vec<String>,
    properties: Vec<String>,
}

impl HeaderNames {
    /// Checks one trimmed header line (number `line_no`); the error is the detail of a
    /// [`PlyError::Header`].
    fn check_line(&mut self, line_no: usize, trimmed: &[u8]) -> Result<HeaderLine, String> {
        if !trimmed.is_ascii() {
            return Err(format!("line {line_no} holds non-ASCII bytes"));
        }
        let s = std::str::from_utf8(trimmed).expect("ASCII");
        let tokens: Vec<&str> = s.split_ascii_whitespace().collect();
        // An all-digit token (a count, a version part) must fit a u64.
        let numeric_ok = |t: &str| !t.bytes().all(|b| b.is_ascii_digit()) || t.parse::<u64>().is_ok();
        match tokens.first().copied() {
            Some("end_header") => return Ok(HeaderLine::End),
            Some("format") => {
                if let Some(v) = tokens.get(2) {
                    if !v.split('.').all(numeric_ok) {
                        return Err(format!("line {line_no}: bad version `{v}`"));
                    }
                }
            }
            Some("element") => {
                if let Some(count) = tokens.get(2) {
                    if !numeric_ok(count) {
                        return Err(format!("line {line_no}: element count `{count}` is too large"));
                    }
                }
                let el = tokens.get(1).copied().unwrap_or_default().to_string();
                if self.elements.contains(&el) {
                    return Err(format!("line {line_no}: element `{el}` is declared twice"));
                }
                self.elements.push(el);
                self.properties.clear();
            }
            Some("property") => {
                let prop = tokens.last().copied().unwrap_or_default().to_string();
                if self.properties.contains(&prop) {
                    let el = self.elements.last().map(String::as_str).unwrap_or("?");
                    return Err(format!("line {line_no}: property `{prop}` of `{el}` is declared twice"));
                }
                self.properties.push(prop);
            }
            _ => {}
        }
        Ok(HeaderLine::More)
    }
}

/// Reads up to `buf.len()` bytes; returns how many were read (less only at end of input).
fn read_full<R: Read>(r: &mut R, buf: &mut [u8]) -> io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// Skips `n` bytes; returns how many were skipped.
fn skip<R: Read>(r: &mut R, n: u64) -> io::Result<u64> {
    io::copy(&mut r.by_ref().take(n), &mut io::sink())
}

/// Skips all records of an element that comes before `vertex`.
fn skip_element<R: Read>(r: &mut R, el: &ElementDef, name: &str) -> Result<(), PlyError> {
    match record_stride(el) {
        Some(stride) => skip_fixed_records(r, el, name, stride),
        None => skip_list_records(r, el, name),
    }
}

/// Bytes of one record of `el`, where it has no list property (every record the same size).
fn record_stride(el: &ElementDef) -> Option<u128> {
    el.properties
        .values()
        .map(|p| match &p.data_type {
            PropertyType::Scalar(t) => Some(Scalar::of(t).size() as u128),
            PropertyType::List(..) => None,
        })
        .sum()
}

/// Skips `el.count` records of `stride` bytes in one go.
fn skip_fixed_records<R: Read>(r: &mut R, el: &ElementDef, name: &str, stride: u128) -> Result<(), PlyError> {
    let total = stride * el.count as u128;
    let want = u64::try_from(total).unwrap_or(u64::MAX);
    let got = skip(r, want).map_err(|cause| PlyError::Io { path: name.into(), cause })?;
    if u128::from(got) < total {
        return Err(truncated_element(name, el, total, got.into()));
    }
    Ok(())
}

/// Skips `el.count` records with list properties, reading each list's length.
fn skip_list_records<R: Read>(r: &mut R, el: &ElementDef, name: &str) -> Result<(), PlyError> {
    let io_err = |cause| PlyError::Io { path: name.into(), cause };
    let mut consumed: u128 = 0;
    let mut scratch = [0u8; 8];
    for _ in 0..el.count {
        for p in el.properties.values() {
            let (count_ty, item) = match &p.data_type {
                PropertyType::Scalar(t) => (None, Scalar::of(t)),
                PropertyType::List(c, t) => (Some(Scalar::of(c)), Scalar::of(t)),
            };
            let items = match count_ty {
                None => 1u64,
                Some(c) => {
                    let got = read_full(r, &mut scratch[..c.size()]).map_err(io_err)?;
                    consumed += got as u128;
                    if got < c.size() {
                        return Err(truncated_element(name, el, consumed - got as u128 + c.size() as u128, consumed));
                    }
                    list_length(c.decode(&scratch), el, &p.name, name)?
                }
            };
            let want = items * item.size() as u64;
            let got = skip(r, want).map_err(io_err)?;
            consumed += u128::from(got);
            if got < want {
                return Err(truncated_element(name, el, consumed - u128::from(got) + u128::from(want), consumed));
            }
        }
    }
    Ok(())
}

/// A list length as read (any PLY scalar type): a whole number in `0..=u32::MAX`.
fn list_length(n: f64, el: &ElementDef, property: &str, name: &str) -> Result<u64, PlyError> {
    if !(0.0..=u32::MAX as f64).contains(&n) || n.fract() != 0.0 {
        return Err(PlyError::Property {
            path: name.into(),
            problem: format!("element `{}`: list `{property}` has length {n}", el.name),
        });
    }
    Ok(n as u64)
}

fn truncated_element(name: &str, el: &ElementDef, expected: u128, found: u128) -> PlyError {
    PlyError::Truncated { path: name.into(), what: format!("element `{}`", el.name), expected, found }
}

/// Where one decoded value comes from.
struct Field {
    offset: usize,
    ty: Scalar,
}

/// A vertex element's properties: each one's name, byte offset and type, and the record size.
struct VertexLayout<'h> {
    offsets: Vec<(&'h str, usize, Scalar)>,
    stride: usize,
}

fn read_impl<R: BufRead>(mut r: R, name: &str, file_len: Option<u64>) -> Result<Gaussians, PlyError> {
    let path = || name.to_string();
    let text = read_header_text(&mut r, name)?;
    let header = Parser::<DefaultElement>::new()
        .read_header(&mut Cursor::new(&text))
        .map_err(|e| PlyError::Header { path: path(), detail: e.to_string() })?;
    match header.encoding {
        Encoding::BinaryLittleEndian => {}
        e => return Err(PlyError::Encoding { path: path(), encoding: e.to_string() }),
    }
    let elements: Vec<&ElementDef> = header.elements.values().collect();
    let vi = elements.iter().position(|e| e.name == "vertex").ok_or_else(|| PlyError::NoVertex { path: path() })?;
    let vertex = elements[vi];
    let layout = vertex_layout(vertex, name)?;
    let degree = sh_degree_of(&layout, name)?;
    let names = required_names(degree);
    let fields: Vec<Field> = names
        .iter()
        .map(|n| {
            layout
                .offsets
                .iter()
                .find(|(p, ..)| p == n)
                .map(|&(_, offset, ty)| Field { offset, ty })
                .ok_or_else(|| PlyError::MissingProperty { path: path(), property: n.clone() })
        })
        .collect::<Result<_, _>>()?;
    // Size check before anything is allocated or skipped.
    if let Some(len) = file_len {
        check_vertex_bytes(len, text.len(), &elements[..vi], vertex.count, layout.stride, name)?;
    }
    for e in &elements[..vi] {
        skip_element(&mut r, e, name)?;
    }
    read_vertices(&mut r, vertex.count, layout.stride, degree, &fields, &names, name)
}

/// Offsets and types of the vertex properties; list properties are refused.
fn vertex_layout<'h>(vertex: &'h ElementDef, name: &str) -> Result<VertexLayout<'h>, PlyError> {
    let mut offsets = Vec::with_capacity(vertex.properties.len());
    let mut stride = 0usize;
    for p in vertex.properties.values() {
        let ty = match &p.data_type {
            PropertyType::Scalar(t) => Scalar::of(t),
            PropertyType::List(..) => {
                return Err(PlyError::Property {
                    path: name.to_string(),
                    problem: format!("vertex property `{}` is a list; only scalar vertex properties are supported", p.name),
                })
            }
        };
        offsets.push((p.name.as_str(), stride, ty));
        stride += ty.size();
    }
    Ok(VertexLayout { offsets, stride })
}

/// The SH degree that the count of `f_rest_<i>` properties gives.
fn sh_degree_of(layout: &VertexLayout<'_>, name: &str) -> Result<u32, PlyError> {
    let rest_count =
        layout.offsets.iter().filter(|(n, ..)| n.strip_prefix("f_rest_").is_some_and(|i| i.parse::<usize>().is_ok())).count();
    (0..=MAX_SH_DEGREE)
        .find(|&d| 3 * sh_rest_coeffs(d) == rest_count)
        .ok_or_else(|| PlyError::ShRestCount { path: name.to_string(), count: rest_count })
}

/// Fails when a file of `len` bytes cannot hold `count` vertices of `stride` bytes after its
/// header and the elements before the vertices (fixed-size ones fully, list properties at
/// least their count byte(s)).
fn check_vertex_bytes(len: u64, header_bytes: usize, before: &[&ElementDef], count: usize, stride: usize, name: &str) -> Result<(), PlyError> {
    let vertex_bytes = count as u128 * stride as u128;
    let mut used = header_bytes as u128;
    for e in before {
        let rec: u128 = e
            .properties
            .values()
            .map(|p| match &p.data_type {
                PropertyType::Scalar(t) | PropertyType::List(t, _) => Scalar::of(t).size() as u128,
            })
            .sum();
        used += rec * e.count as u128;
    }
    let available = u128::from(len).saturating_sub(used);
    if vertex_bytes > available {
        return Err(PlyError::TooLarge { path: name.to_string(), count, expected: vertex_bytes, available });
    }
    Ok(())
}

/// Reads `count` vertex records in chunks of [`CHUNK_BYTES`], decoding `fields` (in the order
/// of `names`, [`required_names`]) and refusing a non-finite value or a short file.
fn read_vertices<R: BufRead>(
    r: &mut R,
    count: usize,
    stride: usize,
    degree: u32,
    fields: &[Field],
    names: &[String],
    name: &str,
) -> Result<Gaussians, PlyError> {
    let path = || name.to_string();
    let k = sh_rest_coeffs(degree);
    let chunk = (CHUNK_BYTES / stride.max(1)).max(1);
    let first = chunk.min(count);
    let mut g = gaussians_with_capacity(degree, first);
    let mut buf = vec![0u8; first * stride];
    let mut vals = vec![0f32; fields.len()];
    let mut done = 0usize;
    while done < count {
        let n = chunk.min(count - done);
        let bytes = &mut buf[..n * stride];
        let got = read_full(r, bytes).map_err(|source| PlyError::Io { path: path(), cause: source })?;
        if got < bytes.len() {
            return Err(PlyError::Truncated {
                path: path(),
                what: format!("vertex data ({count} vertices of {stride} bytes)"),
                expected: count as u128 * stride as u128,
                found: (done * stride + got) as u128,
            });
        }
        for (v, rec) in bytes.chunks_exact(stride).enumerate() {
            decode_vertex(rec, fields, &mut vals).map_err(|(slot, value)| PlyError::NonFinite {
                path: path(),
                index: done + v,
                property: names[slot].clone(),
                value,
            })?;
            push_vertex(&mut g, &vals, k);
        }
        done += n;
    }
    Ok(g)
}

/// An empty model of SH `degree` with room for `n` Gaussians (the first chunk: a header that
/// claims more vertices than the file holds must not reserve their memory).
fn gaussians_with_capacity(degree: u32, n: usize) -> Gaussians {
    let mut g = Gaussians { sh_degree: degree, ..Default::default() };
    g.means.reserve(n);
    g.log_scales.reserve(n);
    g.quats.reserve(n);
    g.opacity_logits.reserve(n);
    g.sh_dc.reserve(n);
    g.sh_rest.reserve(n * sh_rest_coeffs(degree) * 3);
    g
}

/// Decodes one vertex record `rec` into `vals` (f32, one per field), or gives the field
/// index and value of the first that is not finite as f32.
fn decode_vertex(rec: &[u8], fields: &[Field], vals: &mut [f32]) -> Result<(), (usize, f64)> {
    for (slot, (f, out)) in fields.iter().zip(vals.iter_mut()).enumerate() {
        let x = f.ty.decode(&rec[f.offset..]);
        let x32 = x as f32;
        if !x32.is_finite() {
            return Err((slot, x));
        }
        *out = x32;
    }
    Ok(())
}

/// Appends one vertex's values, in [`required_names`] order (the PLY's SH rest is
/// channel-major, the model's coefficient-major).
fn push_vertex(g: &mut Gaussians, s: &[f32], k: usize) {
    g.means.push([s[0], s[1], s[2]]);
    g.sh_dc.push([s[3], s[4], s[5]]);
    for j in 0..k {
        for c in 0..3 {
            g.sh_rest.push(s[6 + c * k + j]);
        }
    }
    let o = 6 + 3 * k;
    g.opacity_logits.push(s[o]);
    g.log_scales.push([s[o + 1], s[o + 2], s[o + 3]]);
    g.quats.push([s[o + 4], s[o + 5], s[o + 6], s[o + 7]]);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_gaussians(degree: u32, n: usize, seed: u64) -> Gaussians {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let mut r = || rng.random_range(-3.0f32..3.0);
        let mut g = Gaussians { sh_degree: degree, ..Default::default() };
        for _ in 0..n {
            g.means.push([r(), r(), r()]);
            g.log_scales.push([r(), r(), r()]);
            g.quats.push([r(), r(), r(), r()]);
            g.opacity_logits.push(r());
            g.sh_dc.push([r(), r(), r()]);
            for _ in 0..3 * sh_rest_coeffs(degree) {
                g.sh_rest.push(r());
            }
        }
        g.validate().unwrap();
        g
    }

    fn bits(g: &Gaussians) -> Vec<u32> {
        let mut v: Vec<u32> = Vec::new();
        v.extend(g.means.iter().flatten().map(|x| x.to_bits()));
        v.extend(g.log_scales.iter().flatten().map(|x| x.to_bits()));
        v.extend(g.quats.iter().flatten().map(|x| x.to_bits()));
        v.extend(g.opacity_logits.iter().map(|x| x.to_bits()));
        v.extend(g.sh_dc.iter().flatten().map(|x| x.to_bits()));
        v.extend(g.sh_rest.iter().map(|x| x.to_bits()));
        v
    }

    fn to_bytes(g: &Gaussians) -> Vec<u8> {
        let mut buf = Vec::new();
        write_ply_to(&mut buf, g).unwrap();
        buf
    }

    fn header_len(bytes: &[u8]) -> usize {
        let end = b"end_header\n";
        bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len()
    }

    fn temp_path(tag: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("splat-ply-tests-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(tag)
    }

    fn err_of(bytes: &[u8]) -> String {
        read_ply_from(bytes, "mem.ply").unwrap_err().to_string()
    }

    #[test]
    fn round_trip_is_bit_exact_for_every_degree() {
        for degree in 0..=MAX_SH_DEGREE {
            let g = random_gaussians(degree, 37, u64::from(degree));
            let bytes = to_bytes(&g);
            let back = read_ply_from(&bytes[..], "mem.ply").unwrap();
            assert_eq!(back.sh_degree, degree);
            assert_eq!(back.len(), g.len());
            assert_eq!(bits(&back), bits(&g), "degree {degree}");

            // The file itself: INRIA's header and channel-major f_rest.
            let h = header_len(&bytes);
            let header = std::str::from_utf8(&bytes[..h]).unwrap();
            let mut want = format!("ply\nformat binary_little_endian 1.0\nelement vertex {}\n", g.len());
            for n in attribute_names(degree) {
                want += &format!("property float {n}\n");
            }
            want += "end_header\n";
            assert_eq!(header, want);
            let k = sh_rest_coeffs(degree);
            let stride = (17 + 3 * k) * 4;
            assert_eq!(bytes.len(), h + g.len() * stride);
            let at = |v: usize, slot: usize| {
                let o = h + v * stride + slot * 4;
                f32::from_le_bytes(bytes[o..o + 4].try_into().unwrap())
            };
            for v in [0, 5, 36] {
                assert_eq!([at(v, 3), at(v, 4), at(v, 5)], [0.0; 3], "normals");
                for c in 0..3 {
                    for j in 0..k {
                        let file = at(v, 9 + c * k + j); // f_rest_{c k + j}
                        assert_eq!(file.to_bits(), g.sh_rest_of(v)[j * 3 + c].to_bits());
                    }
                }
                assert_eq!(at(v, 9 + 3 * k), g.opacity_logits[v]);
                assert_eq!(at(v, 13 + 3 * k), g.quats[v][0], "rot_0 is w");
            }
        }
    }

    #[test]
    fn file_round_trip_is_atomic_and_named() {
        let g = random_gaussians(3, 10, 9);
        let path = temp_path("scene.ply");
        write_ply(&path, &g).unwrap();
        assert!(!tmp_path(&path).exists());
        assert_eq!(bits(&read_ply(&path).unwrap()), bits(&g));
        // An invalid model is refused, naming the file, and leaves the old file intact.
        let mut bad = g.clone();
        bad.means[3][1] = f32::NAN;
        let e = write_ply(&path, &bad).unwrap_err().to_string();
        assert!(e.contains("scene.ply") && e.contains("non-finite"), "{e}");
        assert_eq!(bits(&read_ply(&path).unwrap()), bits(&g));
        // An unwritable destination names the file.
        let e = write_ply(&path.join("no/such/dir.ply"), &g).unwrap_err().to_string();
        assert!(e.contains("dir.ply"), "{e}");
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn empty_model_round_trips() {
        for degree in [0, 3] {
            let g = Gaussians { sh_degree: degree, ..Default::default() };
            let back = read_ply_from(&to_bytes(&g)[..], "mem.ply").unwrap();
            assert_eq!(back, g);
        }
    }

    /// A property of the hand-built file: name, PLY type, and value for vertex `v`.
    struct Prop {
        name: String,
        ty: &'static str,
        value: Box<dyn Fn(usize) -> f64>,
    }

    fn encode(ty: &str, v: f64, out: &mut Vec<u8>) {
        match ty {
            "float" => out.extend_from_slice(&(v as f32).to_le_bytes()),
            "double" => out.extend_from_slice(&v.to_le_bytes()),
            "uchar" => out.push(v as u8),
            "short" => out.extend_from_slice(&(v as i16).to_le_bytes()),
            "int" => out.extend_from_slice(&(v as i32).to_le_bytes()),
            _ => unreachable!("{ty}"),
        }
    }

    /// Degree-1 file with shuffled properties, an extra `uchar` and `double` properties, a
    /// fixed-size element and a list element before `vertex`, and a face element after it.
    fn hand_built(n_vertices: usize) -> (Vec<u8>, Vec<Prop>) {
        // Value of property p (its index in `names`) for vertex v: unique and exact in f32.
        let mut props: Vec<Prop> = Vec::new();
        let names: Vec<String> = attribute_names(1).into_iter().filter(|n| !n.starts_with('n')).collect();
        for (p, n) in names.iter().enumerate() {
            let ty = match n.as_str() {
                "opacity" | "f_rest_4" | "y" => "double",
                "scale_1" => "short",
                _ => "float",
            };
            let value: Box<dyn Fn(usize) -> f64> = if ty == "short" {
                Box::new(move |v| -(v as f64) - 2.0)
            } else {
                Box::new(move |v| v as f64 * 100.0 + p as f64 + 0.25)
            };
            props.push(Prop { name: n.clone(), ty, value });
        }
        props.push(Prop { name: "flags".into(), ty: "uchar", value: Box::new(|v| (v * 7 % 256) as f64) });
        props.push(Prop { name: "nx".into(), ty: "double", value: Box::new(|_| f64::NAN) }); // ignored
        props.push(Prop { name: "segment_id".into(), ty: "int", value: Box::new(|v| v as f64 - 5.0) });
        // A fixed shuffle (a permutation of the indices, by a multiplier coprime to the length).
        let len = props.len();
        assert_eq!(len, 26);
        let order: Vec<usize> = (0..len).map(|i| (i * 11 + 3) % len).collect();
        let mut sorted = order.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..len).collect::<Vec<_>>(), "a permutation");
        let shuffled: Vec<Prop> = {
            let mut slots: Vec<Option<Prop>> = props.into_iter().map(Some).collect();
            order.iter().map(|&i| slots[i].take().unwrap()).collect()
        };

        let mut text = String::from("ply\r\nformat binary_little_endian 1.0\ncomment hand-written\n");
        text += "element camera 2\nproperty float fx\nproperty uchar id\n";
        text += "element material 2\nproperty list uchar int idx\nproperty double shine\n";
        text += &format!("element vertex {n_vertices}\n");
        for p in &shuffled {
            text += &format!("property {} {}\n", p.ty, p.name);
        }
        text += "element face 1\nproperty list uchar int vertex_indices\nend_header\n";
        let mut bytes = text.into_bytes();
        for cam in 0..2 {
            encode("float", 500.0 + cam as f64, &mut bytes);
            encode("uchar", cam as f64, &mut bytes);
        }
        for m in 0..2u8 {
            bytes.push(m + 1); // list of m + 1 ints
            for i in 0..=m {
                encode("int", f64::from(i), &mut bytes);
            }
            encode("double", 0.5, &mut bytes);
        }
        for v in 0..n_vertices {
            for p in &shuffled {
                encode(p.ty, (p.value)(v), &mut bytes);
            }
        }
        bytes.push(3);
        for i in 0..3 {
            encode("int", f64::from(i), &mut bytes);
        }
        (bytes, shuffled)
    }

    #[test]
    fn hand_built_file_loads_into_the_right_fields() {
        let (bytes, props) = hand_built(4);
        let g = read_ply_from(&bytes[..], "hand.ply").unwrap();
        assert_eq!(g.sh_degree, 1);
        assert_eq!(g.len(), 4);
        let val = |name: &str, v: usize| {
            let p = props.iter().find(|p| p.name == name).unwrap();
            (p.value)(v) as f32
        };
        for v in 0..4 {
            assert_eq!(g.means[v], [val("x", v), val("y", v), val("z", v)]);
            assert_eq!(g.sh_dc[v], [val("f_dc_0", v), val("f_dc_1", v), val("f_dc_2", v)]);
            assert_eq!(g.opacity_logits[v], val("opacity", v));
            assert_eq!(g.log_scales[v], [val("scale_0", v), val("scale_1", v), val("scale_2", v)]);
            assert_eq!(g.log_scales[v][1], -(v as f32) - 2.0, "short converted by value");
            assert_eq!(g.quats[v], [val("rot_0", v), val("rot_1", v), val("rot_2", v), val("rot_3", v)]);
            // Channel-major in the file: f_rest_{c * 3 + k} is channel c, coefficient k.
            let rest = g.sh_rest_of(v);
            for c in 0..3 {
                for k in 0..3 {
                    assert_eq!(rest[k * 3 + c], val(&format!("f_rest_{}", c * 3 + k), v), "c={c} k={k}");
                }
            }
            // Spelled out for one entry: coefficient 0, green = f_rest_3; coefficient 1, red = f_rest_1.
            assert_eq!(rest[1], val("f_rest_3", v));
            assert_eq!(rest[3], val("f_rest_1", v));
        }
        // A file on disk reads the same (and the size check counts the elements before vertex).
        let path = temp_path("hand.ply");
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(read_ply(&path).unwrap(), g);
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn missing_file_is_named() {
        let e = read_ply(Path::new("/nonexistent/dir/scene.ply")).unwrap_err();
        assert!(matches!(e, PlyError::Io { .. }));
        // The message carries the cause; it is not also the error's source, which `{:#}` would
        // print a second time.
        assert!(e.to_string().contains("/nonexistent/dir/scene.ply"), "{e}");
        let chained = format!("{:#}", anyhow::Error::new(e));
        assert_eq!(chained.matches("No such file").count(), 1, "{chained}");
    }

    #[test]
    fn not_a_ply() {
        let e = err_of(b"hello world\nthis is text\n");
        assert!(e.contains("mem.ply") && e.contains("not a PLY"), "{e}");
        let e = err_of(&[0u8; 4096]);
        assert!(e.contains("not a PLY"), "{e}");
        let e = err_of(b"");
        assert!(e.contains("not a PLY") && e.contains("empty"), "{e}");
        // A PNG signature.
        let e = err_of(b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR");
        assert!(e.contains("not a PLY"), "{e}");
    }

    fn header_with(format: &str, props: &[&str], count: usize) -> String {
        let mut s = format!("ply\nformat {format} 1.0\nelement vertex {count}\n");
        for p in props {
            s += &format!("property float {p}\n");
        }
        s + "end_header\n"
    }

    fn names(degree: u32) -> Vec<String> {
        attribute_names(degree)
    }

    fn refs(v: &[String]) -> Vec<&str> {
        v.iter().map(String::as_str).collect()
    }

    #[test]
    fn ascii_and_big_endian_are_refused() {
        for (format, shown) in [("ascii", "ascii"), ("binary_big_endian", "binary_big_endian")] {
            let mut bytes = header_with(format, &refs(&names(0)), 1).into_bytes();
            bytes.extend(std::iter::repeat_n(b'0', 100));
            let e = read_ply_from(&bytes[..], "mem.ply").unwrap_err();
            assert!(matches!(e, PlyError::Encoding { .. }), "{e}");
            let e = e.to_string();
            assert!(
                e.contains(shown)
                    && e.contains("not supported")
                    && e.contains("binary_little_endian required"),
                "{e}"
            );
        }
    }

    #[test]
    fn no_vertex_element() {
        let text = "ply\nformat binary_little_endian 1.0\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n";
        let e = read_ply_from(text.as_bytes(), "mem.ply").unwrap_err();
        assert!(matches!(e, PlyError::NoVertex { .. }), "{e}");
        assert!(e.to_string().contains("vertex"), "{e}");
    }

    #[test]
    fn missing_property_is_named() {
        for missing in ["rot_3", "x", "f_dc_1", "opacity", "scale_2"] {
            let all = names(0);
            let props: Vec<&str> = refs(&all).into_iter().filter(|p| *p != missing).collect();
            let e = read_ply_from(header_with("binary_little_endian", &props, 0).as_bytes(), "mem.ply")
                .unwrap_err();
            assert!(matches!(&e, PlyError::MissingProperty { property, .. } if property == missing), "{e}");
            assert!(e.to_string().contains(&format!("`{missing}`")), "{e}");
        }
        // 9 f_rest properties, but f_rest_4 replaced by f_rest_9.
        let all: Vec<String> =
            names(1).into_iter().map(|n| if n == "f_rest_4" { "f_rest_9".into() } else { n }).collect();
        let e = err_of(header_with("binary_little_endian", &refs(&all), 0).as_bytes());
        assert!(e.contains("`f_rest_4`") && e.contains("missing"), "{e}");
    }

    #[test]
    fn bad_f_rest_count_is_named() {
        let mut all = names(0);
        all.extend((0..5).map(|i| format!("f_rest_{i}")));
        let e = read_ply_from(header_with("binary_little_endian", &refs(&all), 0).as_bytes(), "mem.ply")
            .unwrap_err();
        assert!(matches!(e, PlyError::ShRestCount { count: 5, .. }), "{e}");
        assert!(e.to_string().contains("5 `f_rest_*`"), "{e}");
        let mut all = names(3);
        all.push("f_rest_45".into());
        assert!(err_of(header_with("binary_little_endian", &refs(&all), 0).as_bytes()).contains("46"));
    }

    #[test]
    fn vertex_count_larger_than_the_file() {
        let g = random_gaussians(3, 2, 1);
        let bytes = to_bytes(&g);
        let h = header_len(&bytes);
        let claim = 1_000_000_000_000usize;
        let header = String::from_utf8(bytes[..h].to_vec())
            .unwrap()
            .replace("element vertex 2\n", &format!("element vertex {claim}\n"));
        let mut lying = header.into_bytes();
        lying.extend_from_slice(&bytes[h..]);
        // On disk: refused from the header, before allocating.
        let path = temp_path("lying.ply");
        std::fs::write(&path, &lying).unwrap();
        let e = read_ply(&path).unwrap_err();
        let stride = (17 + 45) * 4;
        assert!(
            matches!(e, PlyError::TooLarge { count, expected, available, .. }
                if count == claim && expected == (claim * stride) as u128 && available == (2 * stride) as u128),
            "{e}"
        );
        assert!(e.to_string().contains("lying.ply"), "{e}");
        std::fs::remove_file(&path).unwrap();
        // From a stream (size unknown): a truncated body, memory bounded by what was read.
        let e = read_ply_from(&lying[..], "stream.ply").unwrap_err();
        assert!(
            matches!(e, PlyError::Truncated { expected, found, .. } if expected == (claim * stride) as u128 && found == (2 * stride) as u128),
            "{e}"
        );
        // A count that does not fit in u64 is a header error, not a panic.
        let huge = String::from_utf8(bytes[..h].to_vec())
            .unwrap()
            .replace("element vertex 2\n", "element vertex 123456789012345678901234567890\n");
        let e = err_of(huge.as_bytes());
        assert!(e.contains("bad PLY header") && e.contains("too large"), "{e}");
    }

    #[test]
    fn truncated_body_reports_bytes() {
        let g = random_gaussians(1, 3, 2);
        let bytes = to_bytes(&g);
        let h = header_len(&bytes);
        let stride = (17 + 9) * 4;
        let cut = &bytes[..h + 2 * stride + 10];
        let e = read_ply_from(cut, "cut.ply").unwrap_err();
        assert!(
            matches!(e, PlyError::Truncated { expected, found, .. } if expected == (3 * stride) as u128 && found == (2 * stride + 10) as u128),
            "{e}"
        );
        let msg = e.to_string();
        assert!(
            msg.contains("cut.ply")
                && msg.contains(&format!("expected {} bytes", 3 * stride))
                && msg.contains(&format!("found {}", 2 * stride + 10)),
            "{msg}"
        );
        // On disk the up-front size check catches it.
        let path = temp_path("cut.ply");
        std::fs::write(&path, cut).unwrap();
        assert!(matches!(read_ply(&path).unwrap_err(), PlyError::TooLarge { .. }));
        std::fs::remove_file(&path).unwrap();
        // A header without end_header.
        let e = err_of(&bytes[..h - 4]);
        assert!(e.contains("end_header"), "{e}");
        // An element before vertex that is cut short.
        let (hand, _) = hand_built(2);
        let hh = header_len(&hand);
        let e = err_of(&hand[..hh + 7]);
        assert!(e.contains("element `camera`") && e.contains("expected 10 bytes, found 7"), "{e}");
    }

    #[test]
    fn non_finite_values_are_named() {
        let g = random_gaussians(2, 5, 4);
        let bytes = to_bytes(&g);
        let h = header_len(&bytes);
        let k = sh_rest_coeffs(2);
        let stride = (17 + 3 * k) * 4;
        for (vertex, slot, prop, value) in [
            (3usize, 9 + 7, "f_rest_7", f32::NAN),
            (0, 1, "y", f32::INFINITY),
            (4, 9 + 3 * k + 2, "scale_1", f32::NEG_INFINITY),
        ] {
            let mut b = bytes.clone();
            let o = h + vertex * stride + slot * 4;
            b[o..o + 4].copy_from_slice(&value.to_le_bytes());
            let e = read_ply_from(&b[..], "nan.ply").unwrap_err();
            assert!(
                matches!(&e, PlyError::NonFinite { index, property, .. } if *index == vertex && property == prop),
                "{e}"
            );
            let msg = e.to_string();
            assert!(
                msg.contains("nan.ply") && msg.contains(&format!("vertex {vertex}")) && msg.contains(prop),
                "{msg}"
            );
        }
        // A double too large for f32 is reported with its value.
        let (mut hand, props) = hand_built(2);
        let hh = header_len(&hand);
        let pre = 2 * 5 + (1 + 4 + 8) + (1 + 8 + 8);
        let mut off = hh + pre;
        for p in &props {
            if p.name == "opacity" {
                break;
            }
            off += match p.ty {
                "double" => 8,
                "float" | "int" => 4,
                "short" => 2,
                _ => 1,
            };
        }
        hand[off..off + 8].copy_from_slice(&1e300f64.to_le_bytes());
        let e = err_of(&hand);
        assert!(e.contains("vertex 0") && e.contains("`opacity`") && e.contains("1e300"), "{e}");
    }

    #[test]
    fn malformed_headers_are_errors_not_panics() {
        let base = header_with("binary_little_endian", &refs(&names(0)), 0);
        let dup = base.replace("property float rot_3\n", "property float rot_3\nproperty float x\n");
        assert!(err_of(dup.as_bytes()).contains("`x` of `vertex` is declared twice"));
        let dup_el = base.replace("end_header\n", "element vertex 0\nend_header\n");
        assert!(err_of(dup_el.as_bytes()).contains("declared twice"));
        let version = base.replace("1.0", "99999999999999999999999.0");
        assert!(err_of(version.as_bytes()).contains("bad version"));
        let garbage = base.replace("property float x\n", "property floot x\n");
        assert!(err_of(garbage.as_bytes()).contains("bad PLY header"));
        let non_ascii = base.replace("property float x\n", "comment caf\u{e9}\nproperty float x\n");
        assert!(err_of(non_ascii.as_bytes()).contains("non-ASCII"));
        let list = base.replace("property float x\n", "property list uchar float x\n");
        assert!(err_of(list.as_bytes()).contains("is a list"));
        let mut long = b"ply\n".to_vec();
        long.extend(std::iter::repeat_n(b'a', MAX_HEADER_BYTES + 10));
        assert!(err_of(&long).contains("no `end_header`"));
    }

    /// Load time for a million degree-3 Gaussians (run with `--ignored --nocapture`).
    #[test]
    #[ignore = "timing probe (writes and reads a ~250 MB PLY); the correctness tests above cover the format"]
    fn million_gaussians_load_time() {
        let g = random_gaussians(3, 1_000_000, 5);
        let path = temp_path("million.ply");
        let t = std::time::Instant::now();
        write_ply(&path, &g).unwrap();
        let tw = t.elapsed();
        let t = std::time::Instant::now();
        let back = read_ply(&path).unwrap();
        let tr = t.elapsed();
        println!("1M deg-3 Gaussians: write {tw:?}, read {tr:?}");
        assert_eq!(back.len(), g.len());
        std::fs::remove_file(&path).unwrap();
    }
}
