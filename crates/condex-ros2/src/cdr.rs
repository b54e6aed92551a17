//! CDR, little endian, as ROS 2 serializes messages (OMG CDR version 1, the encapsulation
//! `CDR_LE`): a 4-byte header `00 01 00 00`, then each primitive aligned to its own size (at
//! most 8) counted from the end of the header; strings as a `u32` length that counts the
//! terminating NUL, the bytes and the NUL; sequences as a `u32` count, then the elements;
//! fixed arrays as the elements alone.
//!
//! The reader trusts nothing: every read is bounded by the bytes that are left, a sequence's
//! count is checked against them before anything is allocated (a 12-byte payload cannot ask
//! for gigabytes), strings must be UTF-8 and end in their NUL, booleans must be 0 or 1.

/// The encapsulation header of little-endian plain CDR.
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    #[error("{0} bytes are too short for the 4-byte CDR encapsulation header")]
    NoHeader(usize),
    #[error("encapsulation {0:02x} {1:02x} is not little-endian plain CDR (00 01); big-endian and XCDR2 payloads are not read")]
    Encapsulation(u8, u8),
    #[error("truncated: {field} needs {needed} bytes at offset {offset}, {left} are left")]
    Truncated { field: &'static str, needed: usize, offset: usize, left: usize },
    #[error("{field}: a count of {count} elements of at least {min_size} bytes each cannot fit in the {left} bytes left")]
    Count { field: &'static str, count: u32, min_size: usize, left: usize },
    #[error("{field}: {message}")]
    Invalid { field: &'static str, message: String },
    #[error("{0} bytes follow the message (at most 7 bytes of padding may)")]
    Trailing(usize),
}

/// Writes one message.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    pub fn new() -> Self {
        Self::with_capacity(64)
    }

    pub fn with_capacity(bytes: usize) -> Self {
        let mut buf = Vec::with_capacity(bytes + 4);
        buf.extend_from_slice(&CDR_LE);
        Self { buf }
    }

    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - 4;
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A sequence's element count.
    ///
    /// # Panics
    /// On more than `u32::MAX` elements, which no ROS 2 message can carry.
    pub fn count(&mut self, n: usize) {
        self.u32(u32::try_from(n).expect("a CDR sequence holds at most u32::MAX elements"));
    }

    pub fn string(&mut self, s: &str) {
        self.count(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    pub fn bytes(&mut self, b: &[u8]) {
        self.count(b.len());
        self.buf.extend_from_slice(b);
    }

    pub fn f64_seq(&mut self, v: &[f64]) {
        self.count(v.len());
        self.f64_array(v);
    }

    /// Elements alone (a fixed array, or after a count).
    pub fn f64_array(&mut self, v: &[f64]) {
        if !v.is_empty() {
            self.align(8);
        }
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }

    pub fn string_seq(&mut self, v: &[String]) {
        self.count(v.len());
        for s in v {
            self.string(s);
        }
    }

    /// The whole payload, header included.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads one message.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header; the body follows it.
    pub fn new(payload: &'a [u8]) -> Result<Self, CdrError> {
        let [a, b, _, _, ..] = payload else { return Err(CdrError::NoHeader(payload.len())) };
        if (*a, *b) != (CDR_LE[0], CDR_LE[1]) {
            return Err(CdrError::Encapsulation(*a, *b));
        }
        Ok(Self { body: &payload[4..], pos: 0 })
    }

    /// Bytes not read yet.
    pub fn left(&self) -> usize {
        self.body.len() - self.pos
    }

    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], CdrError> {
        if n > self.left() {
            return Err(CdrError::Truncated { field, needed: n, offset: self.pos + 4, left: self.left() });
        }
        let s = &self.body[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn align(&mut self, n: usize, field: &'static str) -> Result<(), CdrError> {
        let pad = (n - self.pos % n) % n;
        self.take(pad, field).map(|_| ())
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        self.align(N, field)?;
        Ok(self.take(N, field)?.try_into().expect("took N bytes"))
    }

    pub fn u8(&mut self, field: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(1, field)?[0])
    }
    pub fn bool(&mut self, field: &'static str) -> Result<bool, CdrError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(CdrError::Invalid { field, message: format!("a bool is 0 or 1, not {v}") }),
        }
    }
    pub fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.array(field)?))
    }
    pub fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }
    pub fn u64(&mut self, field: &'static str) -> Result<u64, CdrError> {
        Ok(u64::from_le_bytes(self.array(field)?))
    }
    pub fn f32(&mut self, field: &'static str) -> Result<f32, CdrError> {
        Ok(f32::from_le_bytes(self.array(field)?))
    }
    pub fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.array(field)?))
    }

    /// A sequence's count, refused unless `count * min_size` bytes are left: what it then
    /// allocates is bounded by the payload's own size.
    pub fn count(&mut self, min_size: usize, field: &'static str) -> Result<usize, CdrError> {
        let count = self.u32(field)?;
        let fits = (count as usize).checked_mul(min_size).is_some_and(|n| n <= self.left());
        if !fits {
            return Err(CdrError::Count { field, count, min_size, left: self.left() });
        }
        Ok(count as usize)
    }

    /// A string. As Fast-CDR reads them: a length of 0 is the empty string, and bytes that
    /// are not UTF-8 are kept as U+FFFD (a frame id in another encoding does not lose the
    /// message); the terminating NUL is required.
    pub fn string(&mut self, field: &'static str) -> Result<String, CdrError> {
        let n = self.count(1, field)?;
        if n == 0 {
            return Ok(String::new());
        }
        let bytes = self.take(n, field)?;
        let (text, nul) = bytes.split_at(n - 1);
        if nul != [0] {
            return Err(CdrError::Invalid { field, message: "the string does not end in NUL".into() });
        }
        if text.contains(&0) {
            return Err(CdrError::Invalid { field, message: "a NUL inside the string".into() });
        }
        Ok(String::from_utf8_lossy(text).into_owned())
    }

    pub fn bytes(&mut self, field: &'static str) -> Result<Vec<u8>, CdrError> {
        let n = self.count(1, field)?;
        Ok(self.take(n, field)?.to_vec())
    }

    /// A sequence of `f64`: the count, then the elements, aligned to 8.
    pub fn f64_seq(&mut self, field: &'static str) -> Result<Vec<f64>, CdrError> {
        let n = self.u32(field)? as usize;
        if n == 0 {
            return Ok(Vec::new());
        }
        let pad = (8 - self.pos % 8) % 8;
        if n.checked_mul(8).is_none_or(|b| b + pad > self.left()) {
            return Err(CdrError::Count { field, count: n as u32, min_size: 8, left: self.left() });
        }
        (0..n).map(|_| self.f64(field)).collect()
    }

    pub fn f64_array<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for x in &mut out {
            *x = self.f64(field)?;
        }
        Ok(out)
    }

    pub fn string_seq(&mut self, field: &'static str) -> Result<Vec<String>, CdrError> {
        // A string is at least its 4-byte length.
        let n = self.count(4, field)?;
        (0..n).map(|_| self.string(field)).collect()
    }

    /// The end of the message: at most the padding a writer may add to round the payload up.
    pub fn finish(self) -> Result<(), CdrError> {
        match self.left() {
            0..=7 => Ok(()),
            n => Err(CdrError::Trailing(n)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_align_from_the_end_of_the_header() {
        let mut w = CdrWriter::new();
        w.u8(7);
        w.f64(1.5);
        w.string("ab");
        w.u32(9);
        let b = w.finish();
        // header, u8, 7 pad, f64, len 3, "ab\0", 1 pad, u32
        assert_eq!(b.len(), 4 + 1 + 7 + 8 + 4 + 3 + 1 + 4);
        assert_eq!(&b[..5], &[0, 1, 0, 0, 7]);
        assert_eq!(&b[20..27], &[3, 0, 0, 0, b'a', b'b', 0]);
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.f64("b").unwrap(), 1.5);
        assert_eq!(r.string("c").unwrap(), "ab");
        assert_eq!(r.u32("d").unwrap(), 9);
        r.finish().unwrap();
    }

    #[test]
    fn a_huge_count_is_refused_before_allocating() {
        let mut w = CdrWriter::new();
        w.u32(u32::MAX);
        let b = w.finish();
        let e = CdrReader::new(&b).unwrap().f64_seq("position").unwrap_err();
        assert!(matches!(e, CdrError::Count { field: "position", .. }), "{e}");
        let e = CdrReader::new(&b).unwrap().string_seq("name").unwrap_err();
        assert!(matches!(e, CdrError::Count { .. }), "{e}");
    }

    #[test]
    fn bad_strings_bools_and_headers_are_errors() {
        let mut w = CdrWriter::new();
        w.u32(3);
        w.u8(b'a');
        w.u8(b'b');
        w.u8(b'c');
        let b = w.finish();
        assert!(CdrReader::new(&b).unwrap().string("s").unwrap_err().to_string().contains("NUL"));
        let mut w = CdrWriter::new();
        w.u8(2);
        assert!(CdrReader::new(&w.finish()).unwrap().bool("flag").is_err());
        // As Fast-CDR: length 0 is the empty string; bytes that are not UTF-8 are kept lossily.
        let mut w = CdrWriter::new();
        w.u32(0);
        w.u32(3);
        w.u8(0xff);
        w.u8(b'a');
        w.u8(0);
        let b = w.finish();
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.string("empty").unwrap(), "");
        assert_eq!(r.string("latin").unwrap(), "\u{fffd}a");
        assert_eq!(CdrReader::new(&[0, 0, 0, 0]).unwrap_err(), CdrError::Encapsulation(0, 0));
        assert_eq!(CdrReader::new(&[0, 1]).unwrap_err(), CdrError::NoHeader(2));
    }

    proptest::proptest! {
        /// Whatever the bytes, reading them is an error or a value, never a panic.
        #[test]
        fn arbitrary_bytes_never_panic(body in proptest::collection::vec(proptest::num::u8::ANY, 0..64)) {
            let mut payload = CDR_LE.to_vec();
            payload.extend(body);
            let mut r = CdrReader::new(&payload).unwrap();
            let _ = r.string_seq("a").and_then(|_| r.f64_seq("b")).and_then(|_| r.bytes("c"));
        }
    }
}
