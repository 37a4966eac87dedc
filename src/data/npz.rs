//! npy/npz reading and writing through `npyz`, so every file opens with `numpy.load` and files
//! written by numpy (float64, float32, integers, unicode strings) are read.
//!
//! Reading loads a whole archive into memory as [`Array`]s; typed accessors check dtype and shape
//! and return errors that name the file and the array. Writing goes to a temporary file in the
//! destination folder, renamed into place once complete, so a failure never leaves a partial file.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter, Read, Seek, Write};
use std::path::{Path, PathBuf};

use npyz::{TypeChar, WriterBuilder};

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
    /// Arrays present but unreadable (an unsupported dtype): an error only if asked for.
    unreadable: BTreeMap<String, String>,
}

/// Reads one array; the error is a message naming the array (the caller adds the file).
fn read_npy<R: Read>(npy: npyz::NpyFile<R>, name: &str) -> Result<Array, String> {
    let bad = |msg: String| format!("array '{name}': {msg}");
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let fortran = matches!(npy.order(), npyz::Order::Fortran);
    let ts = match npy.dtype() {
        npyz::DType::Plain(ts) => ts,
        other => return Err(bad(format!("unsupported dtype {}", other.descr()))),
    };
    let size = ts.size_field();
    let io = |e: io::Error| bad(format!("cannot read data: {e}"));
    let data = match (ts.type_char(), size) {
        (TypeChar::Float, 8) => Data::F64(npy.into_vec::<f64>().map_err(io)?),
        (TypeChar::Float, 4) => Data::F32(npy.into_vec::<f32>().map_err(io)?),
        (TypeChar::Int, 8) => Data::I64(npy.into_vec::<i64>().map_err(io)?),
        (TypeChar::Int, 4) => Data::I64(widen(npy.into_vec::<i32>().map_err(io)?)),
        (TypeChar::Int, 2) => Data::I64(widen(npy.into_vec::<i16>().map_err(io)?)),
        (TypeChar::Int, 1) => Data::I64(widen(npy.into_vec::<i8>().map_err(io)?)),
        (TypeChar::Uint, 8) => Data::U64(npy.into_vec::<u64>().map_err(io)?),
        (TypeChar::Uint, 4) => Data::U64(widen(npy.into_vec::<u32>().map_err(io)?)),
        (TypeChar::Uint, 2) => Data::U64(widen(npy.into_vec::<u16>().map_err(io)?)),
        (TypeChar::Uint, 1) => Data::U64(widen(npy.into_vec::<u8>().map_err(io)?)),
        (TypeChar::Bool, _) => Data::I64(
            npy.into_vec::<bool>()
                .map_err(io)?
                .into_iter()
                .map(i64::from)
                .collect(),
        ),
        (TypeChar::UnicodeStr, _) | (TypeChar::ByteStr, _) => {
            Data::Str(npy.into_vec::<String>().map_err(io)?)
        }
        _ => return Err(bad(format!("unsupported dtype {ts}"))),
    };
    let mut arr = Array { shape, data };
    if arr.data_len() != arr.len() {
        return Err(bad(format!(
            "{} values for shape {:?}",
            arr.data_len(),
            arr.shape
        )));
    }
    if fortran && arr.shape.len() > 1 {
        arr = to_c_order(arr);
    }
    Ok(arr)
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

fn widen<T: Copy, U: From<T>>(v: Vec<T>) -> Vec<U> {
    v.into_iter().map(U::from).collect()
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
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
        let mut magic = [0u8; 6];
        let n = read_up_to(&mut file, &mut magic).map_err(|e| Error::io(path, e))?;
        file.rewind().map_err(|e| Error::io(path, e))?;
        let mut arrays = BTreeMap::new();
        let mut unreadable = BTreeMap::new();
        if n >= 6 && &magic == b"\x93NUMPY" {
            let npy = npyz::NpyFile::new(io::BufReader::new(file))
                .map_err(|e| Error::bad_file(path, format!("not a valid .npy file: {e}")))?;
            arrays.insert(
                "arr_0".to_string(),
                read_npy(npy, "arr_0").map_err(|e| Error::bad_file(path, e))?,
            );
        } else if n >= 4 && (magic[..4] == *b"PK\x03\x04" || magic[..4] == *b"PK\x05\x06") {
            let mut npz = npyz::npz::NpzArchive::new(io::BufReader::new(file))
                .map_err(|e| Error::bad_file(path, format!("not a valid .npz archive: {e}")))?;
            let names: Vec<String> = npz.array_names().map(str::to_string).collect();
            for name in names {
                let npy = npz
                    .by_name(&name)
                    .map_err(|e| Error::bad_file(path, format!("array '{name}': {e}")))?
                    .ok_or_else(|| Error::bad_file(path, format!("array '{name}' is missing")))?;
                match read_npy(npy, &name) {
                    Ok(arr) => {
                        arrays.insert(name, arr);
                    }
                    Err(e) => {
                        unreadable.insert(name, e);
                    }
                }
            }
        } else {
            return Err(Error::bad_file(path, "neither an .npy nor an .npz file"));
        }
        Ok(Self {
            path: path.to_path_buf(),
            arrays,
            unreadable,
        })
    }

    /// The array `name`, or an error naming the file and the array.
    pub fn get(&self, name: &str) -> Result<&Array> {
        if let Some(e) = self.unreadable.get(name) {
            return Err(Error::bad_file(&self.path, e.clone()));
        }
        self.arrays.get(name).ok_or_else(|| {
            let have: Vec<&str> = self.arrays.keys().map(String::as_str).collect();
            Error::bad_file(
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
                return Err(Error::bad_file(
                    &self.path,
                    format!(
                        "array '{name}' has dtype {}, expected float64 or float32",
                        a.dtype_name()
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
            return Err(Error::bad_file(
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
                .map_err(|_| Error::bad_file(&self.path, format!("array '{name}': value out of range")))?,
            _ => {
                return Err(Error::bad_file(
                    &self.path,
                    format!("array '{name}' has dtype {}, expected integers", a.dtype_name()),
                ));
            }
        };
        Ok((a.shape.clone(), v))
    }

    /// A string scalar (a 0-d or 1-element string array).
    pub fn string(&self, name: &str) -> Result<String> {
        match &self.get(name)?.data {
            Data::Str(v) if v.len() == 1 => Ok(v[0].clone()),
            _ => Err(Error::bad_file(
                &self.path,
                format!("array '{name}' is not a string"),
            )),
        }
    }
}

fn read_up_to(r: &mut impl Read, buf: &mut [u8]) -> io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..])? {
            0 => break,
            k => n += k,
        }
    }
    Ok(n)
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
            return Err(Error::bad_file(
                path,
                format!("parameters have shape {shape:?}, expected (N, P)"),
            ));
        }
    };
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::bad_file(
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

/// Writes `path` atomically: `write` fills a temporary file in the same folder, which is renamed
/// over `path` only when it succeeded. On error nothing is left behind.
pub fn write_atomic(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>) -> Result<()> {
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

fn write_array<W: Write + Seek>(npz: &mut npyz::npz::NpzWriter<W>, name: &str, a: &Array) -> io::Result<()> {
    // A fixed timestamp: the same arrays always give the same bytes.
    let opts = zip::write::FileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .last_modified_time(zip::DateTime::default());
    let shape: Vec<u64> = a.shape.iter().map(|&d| d as u64).collect();
    match &a.data {
        Data::F64(v) => npz
            .array::<f64>(name, opts)?
            .default_dtype()
            .shape(&shape)
            .begin_nd()?
            .extend(v.iter().copied()),
        Data::F32(v) => npz
            .array::<f32>(name, opts)?
            .default_dtype()
            .shape(&shape)
            .begin_nd()?
            .extend(v.iter().copied()),
        Data::I64(v) => npz
            .array::<i64>(name, opts)?
            .default_dtype()
            .shape(&shape)
            .begin_nd()?
            .extend(v.iter().copied()),
        Data::U64(v) => npz
            .array::<u64>(name, opts)?
            .default_dtype()
            .shape(&shape)
            .begin_nd()?
            .extend(v.iter().copied()),
        Data::Str(v) => {
            let width = v.iter().map(|s| s.chars().count()).max().unwrap_or(0).max(1);
            let dtype = npyz::DType::Plain(
                format!("<U{width}")
                    .parse()
                    .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, format!("{e}")))?,
            );
            let mut w = npz
                .array::<str>(name, opts)?
                .dtype(dtype)
                .shape(&shape)
                .begin_nd()?;
            for s in v {
                w.push(s.as_str())?;
            }
            w.finish()
        }
    }
}

/// Writes `arrays` as an `.npz` archive (deflate-compressed), atomically.
pub fn write_npz(path: impl AsRef<Path>, arrays: &[(&str, Array)]) -> Result<()> {
    let path = path.as_ref();
    write_atomic(path, |w| {
        let mut npz = npyz::npz::NpzWriter::new(io::Cursor::new(Vec::new()));
        for (name, a) in arrays {
            write_array(&mut npz, name, a)?;
        }
        let cursor = npz.zip_writer().finish()?;
        w.write_all(cursor.get_ref())
    })
}

/// Writes one float64 array as an `.npy` file, atomically.
pub fn write_npy(path: impl AsRef<Path>, shape: &[usize], data: &[f64]) -> Result<()> {
    let path = path.as_ref();
    let shape: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    write_atomic(path, |w| {
        let mut out = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&shape)
            .writer(w)
            .begin_nd()?;
        out.extend(data.iter().copied())?;
        out.finish()
    })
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
