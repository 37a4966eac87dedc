//! Buffers whose first element sits on a 64-byte boundary: a vector load (16 f32) or an AMX tile
//! row (64 bytes) starting at a multiple of 16 elements then touches one cache line, not two. A
//! `Vec` from the allocator starts 16 bytes past a line; every load from it straddled two lines.

use std::ops::{Deref, DerefMut};

/// `len` elements of `T` (zero, `T::default()`, when new), the first 64-byte aligned.
#[derive(Debug)]
pub struct Aligned<T> {
    buf: Vec<T>,
    off: usize,
    len: usize,
}

impl<T> Default for Aligned<T> {
    fn default() -> Self {
        Self {
            buf: Vec::new(),
            off: 0,
            len: 0,
        }
    }
}

impl<T: Copy + Default> Aligned<T> {
    /// `n` default (zero) elements.
    pub fn zeroed(n: usize) -> Self {
        let mut p = Self::default();
        p.grow(n);
        p
    }

    /// Grows to at least `n` elements (all default after a reallocation; no change when `n`
    /// fits).
    pub fn grow(&mut self, n: usize) {
        if self.len >= n {
            return;
        }
        let size = size_of::<T>().max(1);
        let slack = 64usize.div_ceil(size);
        let buf = vec![T::default(); n + slack];
        let mis = buf.as_ptr() as usize % 64;
        // Allocations are aligned to `T`, so the distance to the next line is whole elements.
        self.off = if mis == 0 { 0 } else { (64 - mis) / size };
        self.buf = buf;
        self.len = n;
    }
}

impl<T: Copy + Default> Clone for Aligned<T> {
    fn clone(&self) -> Self {
        let mut p = Self::zeroed(self.len);
        p.copy_from_slice(self);
        p
    }
}

impl<T> Deref for Aligned<T> {
    type Target = [T];
    fn deref(&self) -> &[T] {
        &self.buf[self.off..self.off + self.len]
    }
}

impl<T> DerefMut for Aligned<T> {
    fn deref_mut(&mut self) -> &mut [T] {
        &mut self.buf[self.off..self.off + self.len]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_on_a_line_and_keeps_its_length() {
        for n in [1usize, 15, 16, 1000, 4097] {
            let a = Aligned::<f32>::zeroed(n);
            assert_eq!(a.as_ptr() as usize % 64, 0);
            assert_eq!(a.len(), n);
            assert!(a.iter().all(|&x| x == 0.0));
            let mut b = Aligned::<u32>::zeroed(n);
            b[n - 1] = 7;
            let c = b.clone();
            assert_eq!(c.as_ptr() as usize % 64, 0);
            assert_eq!(&c[..], &b[..]);
        }
        let mut g = Aligned::<u16>::zeroed(10);
        g[3] = 5;
        g.grow(8);
        assert_eq!((g.len(), g[3]), (10, 5), "a size that fits keeps the contents");
        g.grow(100);
        assert_eq!(g.as_ptr() as usize % 64, 0);
    }
}
