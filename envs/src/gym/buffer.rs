//! Copying numpy arrays (or anything with the buffer protocol) into our buffers and back, without the
//! `numpy` crate and without allocating: a `Py_buffer` on the stack, one conversion loop, release.

use std::ffi::CStr;
use std::mem::MaybeUninit;

use pyo3::ffi;
use pyo3::prelude::*;

/// A C-contiguous view of an object's memory, released when dropped (with the GIL held: a `View` never
/// outlives the `Python` token it was made with).
pub(crate) struct View<'py> {
    raw: ffi::Py_buffer,
    _py: Python<'py>,
}

/// The element type of a buffer, from its struct-module format and item size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Elem {
    Bool,
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F32,
    F64,
}

impl<'py> View<'py> {
    /// Requests a C-contiguous buffer with its format; `writable` also requires it to be writable.
    pub fn get(obj: &Bound<'py, PyAny>, writable: bool) -> PyResult<View<'py>> {
        let mut raw = MaybeUninit::<ffi::Py_buffer>::uninit();
        let mut flags = ffi::PyBUF_FORMAT | ffi::PyBUF_C_CONTIGUOUS;
        if writable {
            flags |= ffi::PyBUF_WRITABLE;
        }
        // SAFETY: obj is a live object (we hold a reference and the GIL); on success the buffer is
        // initialised and we release it exactly once in Drop.
        let rc = unsafe { ffi::PyObject_GetBuffer(obj.as_ptr(), raw.as_mut_ptr(), flags) };
        if rc != 0 {
            return Err(PyErr::fetch(obj.py()));
        }
        Ok(View {
            raw: unsafe { raw.assume_init() },
            _py: obj.py(),
        })
    }

    pub fn elem(&self) -> Option<Elem> {
        let format = if self.raw.format.is_null() {
            b"B".as_slice()
        } else {
            // SAFETY: a non-null format is a NUL-terminated string owned by the exporter.
            unsafe { CStr::from_ptr(self.raw.format) }.to_bytes()
        };
        let code = match format {
            [c] | [b'@' | b'=', c] => *c,
            [b'<', c] if cfg!(target_endian = "little") => *c,
            [b'>' | b'!', c] if cfg!(target_endian = "big") => *c,
            _ => return None,
        };
        let size = self.raw.itemsize as usize;
        Some(match (code, size) {
            (b'?', 1) => Elem::Bool,
            (b'B' | b'c', 1) => Elem::U8,
            (b'b', 1) => Elem::I8,
            (b'H', 2) => Elem::U16,
            (b'h', 2) => Elem::I16,
            (b'I' | b'L', 4) => Elem::U32,
            (b'i' | b'l', 4) => Elem::I32,
            (b'L' | b'Q' | b'N', 8) => Elem::U64,
            (b'l' | b'q' | b'n', 8) => Elem::I64,
            (b'f', 4) => Elem::F32,
            (b'd', 8) => Elem::F64,
            _ => return None,
        })
    }

    pub fn format(&self) -> String {
        if self.raw.format.is_null() {
            return "B".into();
        }
        // SAFETY: as in `elem`.
        unsafe { CStr::from_ptr(self.raw.format) }
            .to_string_lossy()
            .into_owned()
    }

    /// The number of elements.
    pub fn len(&self) -> usize {
        if self.raw.itemsize == 0 {
            0
        } else {
            (self.raw.len / self.raw.itemsize) as usize
        }
    }

    pub fn bytes(&self) -> &[u8] {
        // SAFETY: the exporter guarantees `len` readable bytes at `buf` while the view is held.
        unsafe { std::slice::from_raw_parts(self.raw.buf as *const u8, self.raw.len as usize) }
    }

    /// The memory, for writing. Only for views requested with `writable`.
    pub fn bytes_mut(&mut self) -> &mut [u8] {
        // SAFETY: requested with PyBUF_WRITABLE; we hold the GIL, so no Python code touches it meanwhile.
        unsafe { std::slice::from_raw_parts_mut(self.raw.buf as *mut u8, self.raw.len as usize) }
    }

    /// Converts the elements into `out`, which must have `self.len()` elements.
    pub fn read_f32(&self, elem: Elem, out: &mut [f32]) {
        let b = self.bytes();
        macro_rules! conv {
            ($t:ty) => {{
                const N: usize = std::mem::size_of::<$t>();
                for (o, c) in out.iter_mut().zip(b.chunks_exact(N)) {
                    *o = <$t>::from_ne_bytes(c.try_into().unwrap()) as f32;
                }
            }};
        }
        match elem {
            Elem::F32 => conv!(f32),
            Elem::F64 => conv!(f64),
            Elem::Bool => {
                for (o, &c) in out.iter_mut().zip(b) {
                    *o = f32::from(u8::from(c != 0));
                }
            }
            Elem::U8 => conv!(u8),
            Elem::I8 => conv!(i8),
            Elem::U16 => conv!(u16),
            Elem::I16 => conv!(i16),
            Elem::U32 => conv!(u32),
            Elem::I32 => conv!(i32),
            Elem::U64 => conv!(u64),
            Elem::I64 => conv!(i64),
        }
    }

    /// Copies bytes or booleans (as 0/1) into `out`.
    pub fn read_u8(&self, elem: Elem, out: &mut [u8]) {
        let b = self.bytes();
        match elem {
            Elem::Bool => {
                for (o, &c) in out.iter_mut().zip(b) {
                    *o = u8::from(c != 0);
                }
            }
            _ => out.copy_from_slice(&b[..out.len()]),
        }
    }
}

impl Drop for View<'_> {
    fn drop(&mut self) {
        // SAFETY: obtained by a successful PyObject_GetBuffer and released once; the GIL is held
        // (the view borrows a `Python` token).
        unsafe { ffi::PyBuffer_Release(&mut self.raw) }
    }
}
