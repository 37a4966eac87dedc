//! npy/npz reading and writing, so every file opens with `numpy.load` and files written by numpy
//! (float64, float32, integers, bool, unicode and byte strings) are read.
//!
//! Reading loads a whole archive into memory as [`Array`]s after checking it: each zip entry's
//! CRC-32 (numpy refuses a file whose check fails, so does this), each header's declared size
//! against the bytes present and the memory available. Typed accessors check dtype and shape and
//! return one-line errors that name the file, the array and its dtype as the file gives it.
//! Writing stores arrays uncompressed by default, like `numpy.savez` (deflate on request), to a
//! temporary file in the destination folder, renamed into place once complete, so a failure
//! never leaves a partial file.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// Element data of an array, by dtype.
#[derive(Debug, Clone, PartialEq)]
pub enum Data {
    F64(Vec<f64>),
    F32(Vec<f32>),
    I64(Vec<i64>),
    U64(Vec<u64>),
    /// Unicode strings (numpy `<U`), one per element.
    Str(Vec<String>),
}

/// An n-dimensional array in C order.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub data: Data,
}

impl Array {
    /// A float64 array; `shape` must match `data.len()`.
    #[track_caller]
    pub fn f64(shape: &[usize], data: Vec<f64>) -> Self {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "shape {shape:?}");
        Self {
            shape: shape.to_vec(),
            data: Data::F64(data),
        }
    }
    /// A float32 array.
    #[track_caller]
    pub fn f32(shape: &[usize], data: Vec<f32>) -> Self {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "shape {shape:?}");
        Self {
            shape: shape.to_vec(),
            data: Data::F32(data),
        }
    }
    /// An int64 array.
    #[track_caller]
    pub fn i64(shape: &[usize], data: Vec<i64>) -> Self {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "shape {shape:?}");
        Self {
            shape: shape.to_vec(),
            data: Data::I64(data),
        }
    }
    /// A 0-d unicode string array (`str(np.load(f)["name"])` gives it back).
    pub fn string(s: &str) -> Self {
        Self {
            shape: vec![],
            data: Data::Str(vec![s.to_string()]),
        }
    }
    /// A 0-d int64 scalar.
    pub fn scalar_i64(x: i64) -> Self {
        Self {
            shape: vec![],
            data: Data::I64(vec![x]),
        }
    }
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    /// True when the array has no element.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn dtype_name(&self) -> &'static str {
        match self.data {
            Data::F64(_) => "float64",
            Data::F32(_) => "float32",
            Data::I64(_) => "int64",
            Data::U64(_) => "uint64",
            Data::Str(_) => "str",
        }
    }
}

/// The arrays of an `.npz` file (or the single array of an `.npy`, named `arr_0`), by name.
#[derive(Debug)]
pub struct Npz {
    pub path: PathBuf,
    pub arrays: BTreeMap<String, Array>,
    /// Each array's dtype as the file gives it (numpy names: `int8`, `bool`, `float32`, …).
    dtypes: BTreeMap<String, String>,
    /// Arrays present but unreadable (an unsupported dtype, a malformed header): an error only if
    /// asked for.
    unreadable: BTreeMap<String, String>,
}

/// A Python literal of an npy header (the subset numpy writes).
#[derive(Debug)]
enum Lit {
    Str(String),
    Bool(bool),
    Int(u64),
    None,
    Seq(Vec<Lit>),
    Dict(Vec<(Lit, Lit)>),
}

/// A recursive-descent parser of the header dict; nesting is bounded so hostile input cannot
/// exhaust the stack.
struct LitParser<'a> {
    s: &'a [u8],
    i: usize,
    depth: usize,
}

impl LitParser<'_> {
    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }
    fn err<T>(&self, what: &str) -> Result<T, String> {
        Err(format!("malformed npy header: {what} at byte {}", self.i))
    }
    fn eat(&mut self, c: u8) -> bool {
        self.ws();
        if self.s.get(self.i) == Some(&c) {
            self.i += 1;
            true
        } else {
            false
        }
    }
    fn value(&mut self) -> Result<Lit, String> {
        self.ws();
        if self.depth > 16 {
            return self.err("nesting too deep");
        }
        let Some(&c) = self.s.get(self.i) else {
            return self.err("unexpected end");
        };
        match c {
            b'\'' | b'"' => {
                self.i += 1;
                let start = self.i;
                while self.i < self.s.len() && self.s[self.i] != c {
                    self.i += 1;
                }
                if self.i >= self.s.len() {
                    return self.err("unterminated string");
                }
                let v = String::from_utf8_lossy(&self.s[start..self.i]).into_owned();
                self.i += 1;
                Ok(Lit::Str(v))
            }
            b'0'..=b'9' => {
                let start = self.i;
                while self.i < self.s.len() && self.s[self.i].is_ascii_digit() {
                    self.i += 1;
                }
                let digits = std::str::from_utf8(&self.s[start..self.i]).unwrap_or("");
                let v = digits
                    .parse::<u64>()
                    .map_err(|_| format!("malformed npy header: number {digits} out of range"))?;
                // Python 2 long suffix.
                if self.s.get(self.i) == Some(&b'L') {
                    self.i += 1;
                }
                Ok(Lit::Int(v))
            }
            b'(' | b'[' | b'{' => {
                let close = match c {
                    b'(' => b')',
                    b'[' => b']',
                    _ => b'}',
                };
                self.i += 1;
                self.depth += 1;
                let mut items = Vec::new();
                let mut pairs = Vec::new();
                loop {
                    if self.eat(close) {
                        break;
                    }
                    let k = self.value()?;
                    if c == b'{' {
                        if !self.eat(b':') {
                            return self.err("expected ':'");
                        }
                        let v = self.value()?;
                        pairs.push((k, v));
                    } else {
                        items.push(k);
                    }
                    if self.eat(close) {
                        break;
                    }
                    if !self.eat(b',') {
                        return self.err("expected ','");
                    }
                }
                self.depth -= 1;
                Ok(if c == b'{' {
                    Lit::Dict(pairs)
                } else {
                    Lit::Seq(items)
                })
            }
            _ => {
                for (word, lit) in [
                    ("True", Lit::Bool(true)),
                    ("False", Lit::Bool(false)),
                    ("None", Lit::None),
                ] {
                    if self.s[self.i..].starts_with(word.as_bytes()) {
                        self.i += word.len();
                        return Ok(lit);
                    }
                }
                self.err("unexpected character")
            }
        }
    }
}

/// Element kinds this reader decodes.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Float,
    Int,
    Uint,
    Bool,
    /// numpy `U`: UTF-32 code points, `n` per element.
    Unicode,
    /// numpy `S`: bytes, `n` per element.
    Bytes,
}

/// A parsed `descr`: kind, element size in bytes, byte order, and numpy's name for it.
struct Dtype {
    kind: Kind,
    size: usize,
    big_endian: bool,
    name: String,
}

/// The first character of `s` and the rest (a descr may hold any UTF-8).
fn split_first_char(s: &str) -> (&str, &str) {
    let k = s.chars().next().map_or(0, char::len_utf8);
    s.split_at(k)
}

/// numpy's name for a descr (`<i1` → `int8`, `|b1` → `bool`), for messages.
fn numpy_name(descr: &str) -> String {
    // A hostile descr can be long: messages show its start.
    let descr = match descr.char_indices().nth(24) {
        Some((i, _)) => &descr[..i],
        None => descr,
    };
    let body = descr.trim_start_matches(['<', '>', '|', '=']);
    let (c, n) = split_first_char(body);
    let bits = n.parse::<usize>().map(|b| b * 8);
    match (c, bits) {
        ("f", Ok(b)) => format!("float{b}"),
        ("i", Ok(b)) => format!("int{b}"),
        ("u", Ok(b)) => format!("uint{b}"),
        ("c", Ok(b)) => format!("complex{b}"),
        ("b", _) => "bool".to_string(),
        ("U", _) => format!("str ({descr})"),
        ("S", _) => format!("bytes ({descr})"),
        ("O", _) => "object".to_string(),
        _ => descr.to_string(),
    }
}

fn parse_descr(descr: &str) -> Result<Dtype, String> {
    let name = numpy_name(descr);
    let unsupported = || format!("unsupported dtype {name}");
    let mut chars = descr.chars();
    let (big_endian, body) = match chars.next() {
        Some('>') => (true, chars.as_str()),
        Some('<' | '|' | '=') => (false, chars.as_str()),
        _ => (false, descr),
    };
    let (c, n) = split_first_char(body);
    let n: usize = n.parse().map_err(|_| unsupported())?;
    let (kind, size) = match (c, n) {
        ("f", 4 | 8) => (Kind::Float, n),
        ("i", 1 | 2 | 4 | 8) => (Kind::Int, n),
        ("u", 1 | 2 | 4 | 8) => (Kind::Uint, n),
        ("b", 1) => (Kind::Bool, 1),
        ("U", 1..) => (Kind::Unicode, n.checked_mul(4).ok_or_else(unsupported)?),
        ("S", 1..) => (Kind::Bytes, n),
        _ => return Err(unsupported()),
    };
    Ok(Dtype {
        kind,
        size,
        big_endian,
        name,
    })
}

/// Splits an `.npy` image into (dtype, shape, fortran order, data bytes), checking the magic,
/// the header and that the data holds exactly what the header declares.
/// An npy header: dtype, shape, Fortran order, and the data bytes after it.
type Header<'a> = (Dtype, Vec<usize>, bool, &'a [u8]);

fn parse_header(bytes: &[u8]) -> Result<Header<'_>, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not an .npy array (bad magic)".into());
    }
    let (hlen, start): (usize, usize) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(format!("unsupported npy format version {v}")),
    };
    let end = start
        .checked_add(hlen)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| format!("truncated npy header ({hlen} bytes declared)"))?;
    let mut p = LitParser {
        s: &bytes[start..end],
        i: 0,
        depth: 0,
    };
    let Lit::Dict(pairs) = p.value()? else {
        return Err("malformed npy header: not a dict".into());
    };
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    for (k, v) in pairs {
        match (k, v) {
            (Lit::Str(k), Lit::Str(d)) if k == "descr" => descr = Some(d),
            (Lit::Str(k), Lit::Seq(_)) if k == "descr" => return Err("unsupported dtype (structured)".into()),
            (Lit::Str(k), Lit::Bool(b)) if k == "fortran_order" => fortran = Some(b),
            (Lit::Str(k), Lit::Seq(dims)) if k == "shape" => {
                let mut s = Vec::with_capacity(dims.len());
                for d in dims {
                    match d {
                        Lit::Int(d) => {
                            s.push(usize::try_from(d).map_err(|_| format!("dimension {d} out of range"))?)
                        }
                        _ => return Err("malformed npy header: shape holds a non-integer".into()),
                    }
                }
                shape = Some(s);
            }
            (Lit::Str(k), _) if matches!(k.as_str(), "descr" | "fortran_order" | "shape") => {
                return Err(format!("malformed npy header: bad value for '{k}'"));
            }
            _ => {}
        }
    }
    let (Some(descr), Some(fortran), Some(shape)) = (descr, fortran, shape) else {
        return Err("malformed npy header: needs 'descr', 'fortran_order' and 'shape'".into());
    };
    let dtype = parse_descr(&descr)?;
    let data = &bytes[end..];
    let mut dims: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    dims.push(dtype.size as u64);
    let need = dims.iter().try_fold(1u64, |a, &d| a.checked_mul(d));
    match need {
        Some(n) if n == data.len() as u64 => Ok((dtype, shape, fortran, data)),
        Some(n) => Err(format!(
            "shape {shape:?} of {} needs {n} bytes, the array holds {}",
            dtype.name,
            data.len()
        )),
        None => Err(format!("shape {shape:?} overflows")),
    }
}

fn chunks<const N: usize>(data: &[u8], big: bool) -> impl Iterator<Item = [u8; N]> + '_ {
    data.chunks_exact(N).map(move |c| {
        let mut b: [u8; N] = c.try_into().unwrap_or([0; N]);
        if big {
            b.reverse();
        }
        b
    })
}

/// Decodes one `.npy` image; the error names what is wrong (the caller adds file and array).
/// Sizes are checked against the bytes present before anything is allocated, so the output is
/// never larger than 8 × the input.
fn parse_npy(bytes: &[u8]) -> Result<(Array, String), String> {
    let (dt, shape, fortran, d) = parse_header(bytes)?;
    let big = dt.big_endian;
    let data = match (dt.kind, dt.size) {
        (Kind::Float, 8) => Data::F64(chunks::<8>(d, big).map(f64::from_le_bytes).collect()),
        (Kind::Float, 4) => Data::F32(chunks::<4>(d, big).map(f32::from_le_bytes).collect()),
        (Kind::Int, 8) => Data::I64(chunks::<8>(d, big).map(i64::from_le_bytes).collect()),
        (Kind::Int, 4) => Data::I64(
            chunks::<4>(d, big)
                .map(|b| i32::from_le_bytes(b).into())
                .collect(),
        ),
        (Kind::Int, 2) => Data::I64(
            chunks::<2>(d, big)
                .map(|b| i16::from_le_bytes(b).into())
                .collect(),
        ),
        (Kind::Int, 1) => Data::I64(d.iter().map(|&b| (b as i8).into()).collect()),
        (Kind::Uint, 8) => Data::U64(chunks::<8>(d, big).map(u64::from_le_bytes).collect()),
        (Kind::Uint, 4) => Data::U64(
            chunks::<4>(d, big)
                .map(|b| u32::from_le_bytes(b).into())
                .collect(),
        ),
        (Kind::Uint, 2) => Data::U64(
            chunks::<2>(d, big)
                .map(|b| u16::from_le_bytes(b).into())
                .collect(),
        ),
        (Kind::Uint, 1) => Data::U64(d.iter().map(|&b| b.into()).collect()),
        (Kind::Bool, _) => Data::I64(d.iter().map(|&b| i64::from(b != 0)).collect()),
        (Kind::Unicode, n) => Data::Str(
            d.chunks_exact(n)
                .map(|e| {
                    chunks::<4>(e, big)
                        .map(u32::from_le_bytes)
                        .take_while(|&c| c != 0)
                        .map(|c| char::from_u32(c).unwrap_or(char::REPLACEMENT_CHARACTER))
                        .collect()
                })
                .collect(),
        ),
        (Kind::Bytes, n) => Data::Str(
            d.chunks_exact(n)
                .map(|e| {
                    let len = e.iter().position(|&b| b == 0).unwrap_or(e.len());
                    String::from_utf8_lossy(&e[..len]).into_owned()
                })
                .collect(),
        ),
        _ => return Err(format!("unsupported dtype {}", dt.name)),
    };
    let mut arr = Array { shape, data };
    if fortran && arr.shape.len() > 1 {
        arr = to_c_order(arr);
    }
    Ok((arr, dt.name))
}

impl Array {
    fn data_len(&self) -> usize {
        match &self.data {
            Data::F64(v) => v.len(),
            Data::F32(v) => v.len(),
            Data::I64(v) => v.len(),
            Data::U64(v) => v.len(),
            Data::Str(v) => v.len(),
        }
    }
}

/// Reorders a Fortran-order array's data into C order.
fn to_c_order(a: Array) -> Array {
    fn perm<T: Clone>(v: &[T], shape: &[usize]) -> Vec<T> {
        let n = v.len();
        let nd = shape.len();
        let mut out = Vec::with_capacity(n);
        let mut idx = vec![0usize; nd];
        for _ in 0..n {
            // Fortran offset of the current C-order index.
            let mut off = 0;
            let mut stride = 1;
            for d in 0..nd {
                off += idx[d] * stride;
                stride *= shape[d];
            }
            out.push(v[off].clone());
            for d in (0..nd).rev() {
                idx[d] += 1;
                if idx[d] < shape[d] {
                    break;
                }
                idx[d] = 0;
            }
        }
        out
    }
    let s = a.shape.clone();
    let data = match a.data {
        Data::F64(v) => Data::F64(perm(&v, &s)),
        Data::F32(v) => Data::F32(perm(&v, &s)),
        Data::I64(v) => Data::I64(perm(&v, &s)),
        Data::U64(v) => Data::U64(perm(&v, &s)),
        Data::Str(v) => Data::Str(perm(&v, &s)),
    };
    Array { shape: s, data }
}

impl Npz {
    /// Reads an `.npz` archive, or an `.npy` file as an archive holding one array `arr_0`.
    /// Devices are refused and the file's size is checked against the memory available.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = crate::limits::read_file(path)?;
        Self::from_bytes(path, &bytes)
    }

    /// Parses the bytes of an `.npz` or `.npy` file; `path` names it in errors. Every zip entry's
    /// CRC-32 is verified, and every size a header declares is checked against the bytes present
    /// (and the memory available) before it is allocated.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self> {
        let mut npz = Self {
            path: path.to_path_buf(),
            arrays: BTreeMap::new(),
            dtypes: BTreeMap::new(),
            unreadable: BTreeMap::new(),
        };
        if bytes.starts_with(b"\x93NUMPY") {
            let (arr, dtype) = parse_npy(bytes).map_err(|e| bad_file(path, e))?;
            npz.insert("arr_0".to_string(), Ok((arr, dtype)));
        } else if bytes.starts_with(b"PK\x03\x04") || bytes.starts_with(b"PK\x05\x06") {
            let bad = |msg: String| bad_file(path, msg);
            let mut zip = zip::ZipArchive::new(io::Cursor::new(bytes))
                .map_err(|e| bad(format!("not a valid .npz archive: {}", one_line(&e.to_string()))))?;
            let mut total = 0u64;
            for i in 0..zip.len() {
                let mut entry = zip
                    .by_index(i)
                    .map_err(|e| bad(format!("entry {i}: {}", one_line(&e.to_string()))))?;
                let file_name = entry.name().to_string();
                let name = file_name.strip_suffix(".npy").unwrap_or(&file_name).to_string();
                let size = entry.size();
                // Deflate can expand a small file a thousandfold: the declared size is what
                // would be allocated, so it is checked first; reading stops one byte past it.
                total = total.saturating_add(size);
                crate::limits::check(&path.display().to_string(), total)?;
                let mut buf = Vec::with_capacity(crate::limits::to_usize(
                    &name,
                    size.min(bytes.len() as u64 * 1032),
                )?);
                let read = (&mut entry).take(size.saturating_add(1)).read_to_end(&mut buf);
                let corrupt = || bad(format!("array '{name}': bad CRC-32, the file is corrupted"));
                match read {
                    Err(e) if e.to_string().contains("checksum") => return Err(corrupt()),
                    Err(e) => return Err(bad(format!("array '{name}': {}", one_line(&e.to_string())))),
                    Ok(_) if buf.len() as u64 != size => {
                        return Err(bad(format!(
                            "array '{name}': holds {} bytes, the archive declares {size}",
                            buf.len()
                        )));
                    }
                    Ok(_) if crc32fast::hash(&buf) != entry.crc32() => return Err(corrupt()),
                    Ok(_) => {}
                }
                let parsed = parse_npy(&buf);
                npz.insert(name, parsed);
            }
        } else {
            return Err(bad_file(path, "neither an .npy nor an .npz file"));
        }
        Ok(npz)
    }

    fn insert(&mut self, name: String, parsed: Result<(Array, String), String>) {
        match parsed {
            Ok((arr, dtype)) => {
                debug_assert_eq!(arr.data_len(), arr.len());
                self.dtypes.insert(name.clone(), dtype);
                self.arrays.insert(name, arr);
            }
            Err(e) => {
                self.unreadable
                    .insert(name.clone(), format!("array '{name}': {e}"));
            }
        }
    }

    fn dtype_of(&self, name: &str, a: &Array) -> String {
        self.dtypes
            .get(name)
            .cloned()
            .unwrap_or_else(|| a.dtype_name().to_string())
    }

    /// The array `name`, or an error naming the file and the array.
    pub fn get(&self, name: &str) -> Result<&Array> {
        if let Some(e) = self.unreadable.get(name) {
            return Err(bad_file(&self.path, e.clone()));
        }
        self.arrays.get(name).ok_or_else(|| {
            let have: Vec<&str> = self.arrays.keys().map(String::as_str).collect();
            bad_file(
                &self.path,
                format!("no array '{name}' (has: {})", have.join(", ")),
            )
        })
    }

    /// True if the archive holds `name`.
    pub fn has(&self, name: &str) -> bool {
        self.arrays.contains_key(name) || self.unreadable.contains_key(name)
    }

    /// A floating-point array as f64 (float32 is widened), with its shape. Integer data is an error.
    pub fn floats(&self, name: &str) -> Result<(Vec<usize>, Vec<f64>)> {
        let a = self.get(name)?;
        let v = match &a.data {
            Data::F64(v) => v.clone(),
            Data::F32(v) => v.iter().map(|&x| f64::from(x)).collect(),
            _ => {
                return Err(bad_file(
                    &self.path,
                    format!(
                        "array '{name}' has dtype {}, expected float64 or float32",
                        self.dtype_of(name, a)
                    ),
                ));
            }
        };
        Ok((a.shape.clone(), v))
    }

    /// A floating-point array of exactly `ndim` dimensions.
    pub fn floats_nd(&self, name: &str, ndim: usize) -> Result<(Vec<usize>, Vec<f64>)> {
        let (shape, v) = self.floats(name)?;
        if shape.len() != ndim {
            return Err(bad_file(
                &self.path,
                format!("array '{name}' has shape {shape:?}, expected {ndim} dimensions"),
            ));
        }
        Ok((shape, v))
    }

    /// An integer array as i64 (unsigned values must fit), with its shape.
    pub fn ints(&self, name: &str) -> Result<(Vec<usize>, Vec<i64>)> {
        let a = self.get(name)?;
        let v = match &a.data {
            Data::I64(v) => v.clone(),
            Data::U64(v) => v
                .iter()
                .map(|&x| i64::try_from(x))
                .collect::<Result<_, _>>()
                .map_err(|_| bad_file(&self.path, format!("array '{name}': value out of range")))?,
            _ => {
                return Err(bad_file(
                    &self.path,
                    format!(
                        "array '{name}' has dtype {}, expected integers",
                        self.dtype_of(name, a)
                    ),
                ));
            }
        };
        Ok((a.shape.clone(), v))
    }

    /// A string scalar (a 0-d or 1-element string array).
    pub fn string(&self, name: &str) -> Result<String> {
        match &self.get(name)?.data {
            Data::Str(v) if v.len() == 1 => Ok(v[0].clone()),
            _ => Err(bad_file(&self.path, format!("array '{name}' is not a string"))),
        }
    }
}

/// A file error whose message stays one printable line whatever the file holds: names and
/// dtypes come from the file, so control characters are escaped.
fn bad_file(path: impl Into<PathBuf>, msg: impl Into<String>) -> Error {
    let msg: String = msg.into();
    let clean: String = msg
        .chars()
        .flat_map(|c| -> Vec<char> {
            if c.is_control() {
                c.escape_debug().collect()
            } else {
                vec![c]
            }
        })
        .collect();
    Error::bad_file(path, clean)
}

/// The first line of a library's message (some span several).
fn one_line(s: &str) -> String {
    s.lines().next().unwrap_or("").trim().to_string()
}

/// Reads an `(N, P)` float matrix of controller parameters from an `.npy` file, or from the
/// `params` array of an `.npz`. Rejects non-float dtypes, other shapes, and non-finite values.
pub fn read_params(path: impl AsRef<Path>) -> Result<(usize, usize, Vec<f64>)> {
    let path = path.as_ref();
    let npz = Npz::read(path)?;
    let name = if npz.has("params") || !npz.has("arr_0") {
        "params"
    } else {
        "arr_0"
    };
    let (shape, v) = npz.floats(name)?;
    let (n, p) = match shape[..] {
        [n, p] => (n, p),
        [p] => (1, p),
        _ => {
            return Err(bad_file(
                path,
                format!("parameters have shape {shape:?}, expected (N, P)"),
            ));
        }
    };
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(bad_file(
            path,
            format!(
                "parameter row {}, column {} is {} (must be finite)",
                i / p.max(1),
                i % p.max(1),
                v[i]
            ),
        ));
    }
    Ok((n, p, v))
}

/// Refuses an output path that exists and is not a regular file: renaming over a device node,
/// FIFO or socket would replace it (as root, `/dev/null` itself), and a directory cannot be
/// replaced. Call it before the work that produces the output, so the work is not lost.
pub fn check_output(path: &Path) -> Result<()> {
    match std::fs::metadata(path) {
        Ok(m) if m.is_dir() => Err(bad_file(path, "is a directory, not a file")),
        Ok(m) if !m.is_file() => Err(bad_file(
            path,
            "exists and is not a regular file (a device, FIFO or socket): not replaced",
        )),
        _ => Ok(()),
    }
}

/// Writes `path` atomically: `write` fills a temporary file in the same folder, which is renamed
/// over `path` only when it succeeded. On error nothing is left behind.
pub fn write_atomic(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>) -> Result<()> {
    check_output(path)?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    // Outputs are ordinary files: readable by others (tempfile's default would be 0600).
    let mut builder = tempfile::Builder::new();
    builder.prefix(".mbns-").suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o644));
    }
    let tmp = builder.tempfile_in(dir).map_err(|e| Error::io(dir, e))?;
    let (file, tmp_path) = tmp.into_parts();
    let mut w = BufWriter::new(file);
    write(&mut w)
        .and_then(|_| w.flush())
        .map_err(|e| Error::io(path, e))?;
    let file = w.into_inner().map_err(|e| Error::io(path, e.into_error()))?;
    file.sync_all().map_err(|e| Error::io(path, e))?;
    tmp_path.persist(path).map_err(|e| Error::io(path, e.error))?;
    Ok(())
}

/// How [`write_npz_with`] stores arrays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// Uncompressed, like `numpy.savez`: writing costs a copy.
    #[default]
    Stored,
    /// Deflated, like `numpy.savez_compressed`: smaller, for archives kept in a repository.
    Deflated,
}

/// The npy header (magic, version, padded dict) for an array of `descr` and `shape`, as numpy
/// writes it: the data starts on a 64-byte boundary.
fn npy_header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims = match shape {
        [d] => format!("({d},)"),
        _ => format!(
            "({})",
            shape.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")
        ),
    };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {dims}, }}");
    let (version, prefix) = if dict.len() + 11 < 65_536 {
        (1u8, 10)
    } else {
        (2u8, 12)
    };
    let total = (prefix + dict.len() + 1).div_ceil(64) * 64;
    while prefix + dict.len() + 1 < total {
        dict.push(' ');
    }
    dict.push('\n');
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"\x93NUMPY");
    out.extend_from_slice(&[version, 0]);
    if version == 1 {
        out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(dict.len() as u32).to_le_bytes());
    }
    out.extend_from_slice(dict.as_bytes());
    out
}

/// Writes `v`'s little-endian bytes in blocks (one write per 64 KB, not per element).
fn write_le<T: Copy, const N: usize>(
    w: &mut impl Write,
    v: &[T],
    le: impl Fn(T) -> [u8; N],
) -> io::Result<()> {
    let mut buf = Vec::with_capacity(8192 * N);
    for block in v.chunks(8192) {
        buf.clear();
        for &x in block {
            buf.extend_from_slice(&le(x));
        }
        w.write_all(&buf)?;
    }
    Ok(())
}

/// Writes the `.npy` image of `a` (header, then data).
fn write_npy_image(w: &mut impl Write, a: &Array) -> io::Result<()> {
    match &a.data {
        Data::F64(v) => {
            w.write_all(&npy_header("<f8", &a.shape))?;
            write_le(w, v, f64::to_le_bytes)
        }
        Data::F32(v) => {
            w.write_all(&npy_header("<f4", &a.shape))?;
            write_le(w, v, f32::to_le_bytes)
        }
        Data::I64(v) => {
            w.write_all(&npy_header("<i8", &a.shape))?;
            write_le(w, v, i64::to_le_bytes)
        }
        Data::U64(v) => {
            w.write_all(&npy_header("<u8", &a.shape))?;
            write_le(w, v, u64::to_le_bytes)
        }
        Data::Str(v) => {
            let width = v.iter().map(|s| s.chars().count()).max().unwrap_or(0).max(1);
            w.write_all(&npy_header(&format!("<U{width}"), &a.shape))?;
            let mut buf = Vec::with_capacity(width * 4);
            for s in v {
                buf.clear();
                let mut n = 0;
                for c in s.chars() {
                    buf.extend_from_slice(&(c as u32).to_le_bytes());
                    n += 1;
                }
                buf.resize(buf.len() + (width - n) * 4, 0);
                w.write_all(&buf)?;
            }
            Ok(())
        }
    }
}

/// Bytes of `a`'s data (an upper bound for strings), to decide when zip64 is needed.
fn data_bytes(a: &Array) -> u64 {
    let n = a.len() as u64;
    match &a.data {
        Data::F32(_) => n * 4,
        Data::Str(v) => n * 4 * v.iter().map(|s| s.chars().count()).max().unwrap_or(1).max(1) as u64,
        _ => n * 8,
    }
}

/// Writes `arrays` as an `.npz` archive, stored uncompressed like `numpy.savez`, atomically.
pub fn write_npz(path: impl AsRef<Path>, arrays: &[(&str, Array)]) -> Result<()> {
    write_npz_with(path, arrays, Compression::Stored)
}

/// Writes `arrays` as an `.npz` archive with the given compression, atomically. The bytes depend
/// only on the arrays (a fixed timestamp).
pub fn write_npz_with(
    path: impl AsRef<Path>,
    arrays: &[(&str, Array)],
    compression: Compression,
) -> Result<()> {
    let path = path.as_ref();
    let method = match compression {
        Compression::Stored => zip::CompressionMethod::Stored,
        Compression::Deflated => zip::CompressionMethod::Deflated,
    };
    write_atomic(path, |w| {
        let mut zip = zip::ZipWriter::new(w);
        for (name, a) in arrays {
            let opts = zip::write::FileOptions::default()
                .compression_method(method)
                .last_modified_time(zip::DateTime::default())
                .large_file(data_bytes(a) > u32::MAX as u64 / 2);
            zip.start_file(format!("{name}.npy"), opts)?;
            write_npy_image(&mut zip, a)?;
        }
        zip.finish()?;
        Ok(())
    })
}

/// Writes one float64 array as an `.npy` file, atomically.
pub fn write_npy(path: impl AsRef<Path>, shape: &[usize], data: &[f64]) -> Result<()> {
    let path = path.as_ref();
    let a = Array::f64(shape, data.to_vec());
    write_atomic(path, |w| write_npy_image(w, &a))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npz_round_trip_all_dtypes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npz");
        let arrays = [
            ("x", Array::f64(&[2, 3], vec![1.0, 2.0, f64::NAN, 4.0, 5.0, 6.0])),
            ("y", Array::f32(&[3], vec![1.5, -2.0, 3.25])),
            ("n", Array::i64(&[2], vec![7, -1])),
            ("s", Array::string("random-actions")),
            ("k", Array::scalar_i64(42)),
        ];
        write_npz(&p, &arrays).unwrap();
        let r = Npz::read(&p).unwrap();
        let (s, x) = r.floats("x").unwrap();
        assert_eq!(s, vec![2, 3]);
        assert_eq!(x[0], 1.0);
        assert!(x[2].is_nan());
        assert_eq!(r.floats("y").unwrap().1, vec![1.5, -2.0, 3.25]);
        assert_eq!(r.ints("n").unwrap().1, vec![7, -1]);
        assert_eq!(r.string("s").unwrap(), "random-actions");
        assert_eq!(r.ints("k").unwrap(), (vec![], vec![42]));
        assert!(r.ints("x").is_err());
        let e = r.floats("nope").unwrap_err().to_string();
        assert!(e.contains("a.npz") && e.contains("nope"), "{e}");
        // Nothing but the file itself is left in the folder.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn npz_is_stored_by_default_and_deflated_on_request() {
        let dir = tempfile::tempdir().unwrap();
        let data: Vec<f64> = (0..4096).map(|i| (i % 7) as f64).collect();
        let arrays = [
            ("x", Array::f64(&[64, 64], data.clone())),
            ("s", Array::string("arm")),
        ];
        let (stored, deflated) = (dir.path().join("s.npz"), dir.path().join("d.npz"));
        write_npz(&stored, &arrays).unwrap();
        write_npz_with(&deflated, &arrays, Compression::Deflated).unwrap();
        for (p, want) in [
            (&stored, zip::CompressionMethod::Stored),
            (&deflated, zip::CompressionMethod::Deflated),
        ] {
            let mut z = zip::ZipArchive::new(File::open(p).unwrap()).unwrap();
            for i in 0..z.len() {
                let f = z.by_index(i).unwrap();
                assert_eq!(f.compression(), want, "{} in {}", f.name(), p.display());
            }
            assert_eq!(Npz::read(p).unwrap().floats("x").unwrap().1, data);
        }
        // Stored, the archive is the arrays' bytes plus headers: writing it is a copy.
        let len = std::fs::metadata(&stored).unwrap().len();
        assert!(len > 8 * 4096 && len < 8 * 4096 + 1024, "{len} bytes");
        assert!(std::fs::metadata(&deflated).unwrap().len() < len / 4);
    }

    #[test]
    fn npy_round_trip_and_params() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("p.npy");
        write_npy(&p, &[2, 2], &[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(read_params(&p).unwrap(), (2, 2, vec![1.0, 2.0, 3.0, 4.0]));
        write_npy(&p, &[1, 2], &[1.0, f64::INFINITY]).unwrap();
        let e = read_params(&p).unwrap_err().to_string();
        assert!(e.contains("inf") && e.contains("p.npy"), "{e}");
    }

    #[test]
    fn corrupt_and_missing_files_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.npy");
        std::fs::write(&p, b"\x93NUMPY\x01\x00garbage").unwrap();
        assert!(Npz::read(&p).unwrap_err().to_string().contains("bad.npy"));
        std::fs::write(&p, b"hello").unwrap();
        assert!(Npz::read(&p).is_err());
        assert!(Npz::read(dir.path().join("missing.npz")).is_err());
    }

    #[test]
    fn fortran_order_is_reordered() {
        let a = Array {
            shape: vec![2, 3],
            data: Data::F64(vec![1.0, 4.0, 2.0, 5.0, 3.0, 6.0]),
        };
        assert_eq!(to_c_order(a).data, Data::F64(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]));
    }

    #[test]
    fn failed_write_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.npz");
        let r = write_atomic(&p, |_| Err(io::Error::other("boom")));
        assert!(r.is_err());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
