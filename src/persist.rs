//! # A small exact binary encoding, for checkpoint files
//!
//! [`Enc`] appends little-endian integers, f64 bit patterns, strings and arrays to a byte buffer;
//! [`Dec`] reads them back in the same order. Floats travel as their bits, so every value
//! (NaN payloads and signed zeros included) comes back identical: a run resumed from a
//! checkpoint repeats the uninterrupted run bitwise. f32 fields are widened to f64 (exact) and
//! narrowed back (exact, since the value came from an f32).
//!
//! Every read is bounds-checked: a truncated or foreign buffer is an error naming the field that
//! did not fit, never a panic. [`fnv1a`] is the checksum of the files built on this (64-bit
//! FNV-1a: not cryptographic, but it catches truncation and bit rot).

/// Appends values to a byte buffer.
#[derive(Debug, Default)]
pub struct Enc {
    pub buf: Vec<u8>,
}

impl Enc {
    pub fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn i64(&mut self, v: i64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }
    pub fn str(&mut self, s: &str) {
        self.u64(s.len() as u64);
        self.buf.extend_from_slice(s.as_bytes());
    }
    pub fn bytes(&mut self, b: &[u8]) {
        self.u64(b.len() as u64);
        self.buf.extend_from_slice(b);
    }
    /// A length, then the values.
    pub fn f64s(&mut self, v: &[f64]) {
        self.u64(v.len() as u64);
        self.buf.reserve(8 * v.len());
        for x in v {
            self.f64(*x);
        }
    }
    /// A length, then the values widened to f64.
    pub fn reals<T: Stored>(&mut self, v: &[T]) {
        self.u64(v.len() as u64);
        self.buf.reserve(8 * v.len());
        for x in v {
            self.f64(x.widen());
        }
    }
    pub fn points(&mut self, v: &[[f64; 3]]) {
        self.u64(v.len() as u64);
        for p in v {
            p.iter().for_each(|c| self.f64(*c));
        }
    }
}

/// Reads values written by [`Enc`], in the same order.
#[derive(Debug)]
pub struct Dec<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> Dec<'a> {
    pub fn new(buf: &'a [u8]) -> Dec<'a> {
        Dec { buf, at: 0 }
    }

    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.buf.len() - self.at
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        if self.remaining() < n {
            return Err(format!("`{what}` needs {n} bytes at offset {}, only {} are left", self.at, self.remaining()));
        }
        let s = &self.buf[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }

    pub fn u64(&mut self, what: &str) -> Result<u64, String> {
        let b = self.take(8, what)?;
        Ok(u64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
    pub fn i64(&mut self, what: &str) -> Result<i64, String> {
        Ok(self.u64(what)? as i64)
    }
    pub fn f64(&mut self, what: &str) -> Result<f64, String> {
        Ok(f64::from_bits(self.u64(what)?))
    }
    pub fn bool(&mut self, what: &str) -> Result<bool, String> {
        match self.take(1, what)?[0] {
            0 => Ok(false),
            1 => Ok(true),
            b => Err(format!("`{what}` is byte {b}, not a boolean (0 or 1)")),
        }
    }
    /// A length written by [`Enc`]: at most what the rest of the buffer can hold at `unit` bytes
    /// per element (so a corrupt length is an error, not a huge allocation).
    pub fn len(&mut self, what: &str, unit: usize) -> Result<usize, String> {
        let n = self.u64(what)?;
        let max = self.remaining() / unit.max(1);
        if n > max as u64 {
            return Err(format!("`{what}` claims {n} elements, the rest of the buffer holds at most {max}"));
        }
        Ok(n as usize)
    }
    pub fn str(&mut self, what: &str) -> Result<String, String> {
        let n = self.len(what, 1)?;
        let b = self.take(n, what)?;
        String::from_utf8(b.to_vec()).map_err(|_| format!("`{what}` is not UTF-8"))
    }
    pub fn bytes(&mut self, what: &str) -> Result<Vec<u8>, String> {
        let n = self.len(what, 1)?;
        Ok(self.take(n, what)?.to_vec())
    }
    pub fn f64s(&mut self, what: &str) -> Result<Vec<f64>, String> {
        let n = self.len(what, 8)?;
        (0..n).map(|_| self.f64(what)).collect()
    }
    /// Values into `out`, whose length must be the stored one.
    pub fn reals_into<T: Stored>(&mut self, what: &str, out: &mut [T]) -> Result<(), String> {
        let n = self.len(what, 8)?;
        if n != out.len() {
            return Err(format!("`{what}` holds {n} values, this run has {}", out.len()));
        }
        for o in out.iter_mut() {
            *o = T::narrow(self.f64(what)?);
        }
        Ok(())
    }
    pub fn points(&mut self, what: &str) -> Result<Vec<[f64; 3]>, String> {
        let n = self.len(what, 24)?;
        (0..n).map(|_| Ok([self.f64(what)?, self.f64(what)?, self.f64(what)?])).collect()
    }
}

/// 64-bit FNV-1a of `bytes`, continuing from `h` (start from [`FNV_OFFSET`]).
pub fn fnv1a(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The FNV-1a offset basis.
pub const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// A `fmt::Write` sink that hashes what is written (a fingerprint of a `Debug` form without
/// building the string).
pub struct FnvWriter(pub u64);

impl std::fmt::Write for FnvWriter {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        self.0 = fnv1a(self.0, s.as_bytes());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_come_back_bitwise_and_a_short_buffer_is_an_error() {
        let mut e = Enc::default();
        e.u64(u64::MAX);
        e.i64(-7);
        e.f64(-0.0);
        e.f64(f64::from_bits(0x7ff8_0000_dead_beef));
        e.bool(true);
        e.str("aorta ∅");
        e.f64s(&[1.0 / 3.0, f64::MIN_POSITIVE]);
        e.reals::<f32>(&[0.1f32, -3.5e-30]);
        e.points(&[[1.0, 2.0, 3.0]]);
        let mut d = Dec::new(&e.buf);
        assert_eq!(d.u64("a").unwrap(), u64::MAX);
        assert_eq!(d.i64("b").unwrap(), -7);
        assert_eq!(d.f64("c").unwrap().to_bits(), (-0.0f64).to_bits());
        assert_eq!(d.f64("d").unwrap().to_bits(), 0x7ff8_0000_dead_beef);
        assert!(d.bool("e").unwrap());
        assert_eq!(d.str("f").unwrap(), "aorta ∅");
        assert_eq!(d.f64s("g").unwrap(), vec![1.0 / 3.0, f64::MIN_POSITIVE]);
        let mut r = [0f32; 2];
        d.reals_into("h", &mut r).unwrap();
        assert_eq!(r.map(f32::to_bits), [0.1f32.to_bits(), (-3.5e-30f32).to_bits()]);
        assert_eq!(d.points("i").unwrap(), vec![[1.0, 2.0, 3.0]]);
        assert_eq!(d.remaining(), 0);
        // Truncated: the error names the field; a corrupt length is refused before allocating.
        let err = Dec::new(&e.buf[..12]).f64s("velocity").unwrap_err();
        assert!(err.contains("`velocity`"), "{err}");
        let mut bad = Enc::default();
        bad.u64(1 << 60);
        let err = Dec::new(&bad.buf).f64s("pressure").unwrap_err();
        assert!(err.contains("claims") && err.contains("`pressure`"), "{err}");
        let mut wrong = [0f64; 3];
        let err = Dec::new(&e.buf[e.buf.len() - 32..]).reals_into("x", &mut wrong).unwrap_err();
        assert!(err.contains("holds 1 values, this run has 3"), "{err}");
    }

    #[test]
    fn fnv1a_matches_the_published_test_vectors() {
        // From the FNV reference test suite (64-bit FNV-1a).
        assert_eq!(fnv1a(FNV_OFFSET, b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(FNV_OFFSET, b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(FNV_OFFSET, b"foobar"), 0x8594_4171_f739_67e8);
    }
}

/// A floating-point value stored widened to f64 (the grid fields' `f32` or `f64`).
pub trait Stored: Copy {
    fn widen(self) -> f64;
    /// Back from f64: exact for a value that was widened from this type.
    fn narrow(x: f64) -> Self;
}

impl Stored for f64 {
    fn widen(self) -> f64 {
        self
    }
    fn narrow(x: f64) -> f64 {
        x
    }
}

impl Stored for f32 {
    fn widen(self) -> f64 {
        self as f64
    }
    fn narrow(x: f64) -> f32 {
        x as f32
    }
}
