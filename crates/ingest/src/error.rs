//! The one error type of the crate: every refusal names the file, where in
//! it (line or byte offset) and the rule that was broken, so a user with a
//! 2 GB recording can go straight to the offending spot.

use core::fmt;

/// Where in a file a problem is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Location {
    /// Nothing more precise than the file (e.g. it cannot be read).
    File,
    /// A 1-based line of a text file or a text header.
    Line(usize),
    /// A 0-based byte offset into the file (binary data).
    Byte(u64),
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::File => Ok(()),
            Self::Line(line) => write!(f, ":{line}"),
            Self::Byte(offset) => write!(f, ": byte {offset}"),
        }
    }
}

/// A file (or buffer) could not be turned into points.
///
/// Displays as `FILE:LINE: RULE` or `FILE: byte OFFSET: RULE`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}{at}: {rule}")]
pub struct IngestError {
    /// The file name as given (or a label for an in-memory buffer).
    pub file: String,
    /// Where in the file.
    pub at: Location,
    /// The rule that was broken, with the offending value.
    pub rule: String,
}

impl IngestError {
    /// An error at `at` in `file`.
    pub fn new(file: impl Into<String>, at: Location, rule: impl Into<String>) -> Self {
        Self {
            file: file.into(),
            at,
            rule: rule.into(),
        }
    }

    /// An error about the whole file.
    pub fn file(file: impl Into<String>, rule: impl Into<String>) -> Self {
        Self::new(file, Location::File, rule)
    }

    /// An error at a 1-based line.
    pub fn line(file: impl Into<String>, line: usize, rule: impl Into<String>) -> Self {
        Self::new(file, Location::Line(line), rule)
    }

    /// An error at a byte offset.
    pub fn byte(file: impl Into<String>, offset: usize, rule: impl Into<String>) -> Self {
        Self::new(file, Location::Byte(offset as u64), rule)
    }
}

/// Scalar types shared by the PCD, PLY and PointCloud2 parsers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Scalar {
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
    pub(crate) const fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    pub(crate) const fn is_float(self) -> bool {
        matches!(self, Self::F32 | Self::F64)
    }

    /// Reads a float scalar at the start of `b` (the caller checked the
    /// length and that the type is a float).
    pub(crate) fn read_float(self, b: &[u8], big_endian: bool) -> f32 {
        match self {
            Self::F64 => {
                let raw: [u8; 8] = b[..8].try_into().expect("length checked");
                (if big_endian {
                    f64::from_be_bytes(raw)
                } else {
                    f64::from_le_bytes(raw)
                }) as f32
            }
            _ => {
                let raw: [u8; 4] = b[..4].try_into().expect("length checked");
                if big_endian {
                    f32::from_be_bytes(raw)
                } else {
                    f32::from_le_bytes(raw)
                }
            }
        }
    }

    /// Reads an unsigned integer scalar (PLY list counts).
    pub(crate) fn read_count(self, b: &[u8], big_endian: bool) -> Option<u64> {
        let n = self.size();
        let mut raw = [0u8; 8];
        if big_endian {
            raw[8 - n..].copy_from_slice(&b[..n]);
            let v = u64::from_be_bytes(raw);
            self.count_from(v)
        } else {
            raw[..n].copy_from_slice(&b[..n]);
            let v = u64::from_le_bytes(raw);
            self.count_from(v)
        }
    }

    fn count_from(self, v: u64) -> Option<u64> {
        // A negative signed count is invalid; detect the sign bit.
        let bits = self.size() * 8;
        match self {
            Self::F32 | Self::F64 => None,
            Self::I8 | Self::I16 | Self::I32 if (v >> (bits - 1)) & 1 == 1 => None,
            _ => Some(v),
        }
    }
}
