//! The domain rule: how a stack's `domain` becomes an iceoryx2 prefix.
//!
//! iceoryx2 finds its files (`/dev/shm/<prefix>…`, `/tmp/iceoryx2/…/<prefix>…`)
//! by plain string prefix. If the prefix were the bare domain, domain `demo`
//! would also match the files of domain `demo2`. The prefix is therefore the
//! domain followed by [`DOMAIN_SEPARATOR`], a character a domain may not
//! contain, so no domain's prefix is a prefix of another's.

use core::fmt;

/// Appended to the domain to form the iceoryx2 prefix.
pub const DOMAIN_SEPARATOR: char = '.';

/// Longest domain accepted: leaves room in a 255-byte file name for
/// iceoryx2's hash and suffixes.
pub const DOMAIN_MAX_LEN: usize = 64;

/// Why a domain string is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DomainError {
    /// The domain is empty.
    Empty,
    /// Longer than [`DOMAIN_MAX_LEN`] bytes (carries the length).
    TooLong(usize),
    /// Contains a character outside `[A-Za-z0-9_-]` (carries it).
    InvalidCharacter(char),
}

impl fmt::Display for DomainError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Empty => write!(f, "domain is empty"),
            Self::TooLong(len) => write!(
                f,
                "domain is {len} bytes long, at most {DOMAIN_MAX_LEN} are allowed"
            ),
            Self::InvalidCharacter(c) => write!(
                f,
                "domain contains {c:?}; only ASCII letters, digits, '_' and '-' are allowed"
            ),
        }
    }
}

impl core::error::Error for DomainError {}

/// Checks a domain: 1 to [`DOMAIN_MAX_LEN`] characters of `[A-Za-z0-9_-]`.
pub fn validate_domain(domain: &str) -> Result<(), DomainError> {
    if domain.is_empty() {
        return Err(DomainError::Empty);
    }
    if domain.len() > DOMAIN_MAX_LEN {
        return Err(DomainError::TooLong(domain.len()));
    }
    match domain
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
    {
        Some(c) => Err(DomainError::InvalidCharacter(c)),
        None => Ok(()),
    }
}

/// The iceoryx2 `config.global.prefix` of a domain: `"<domain>."`.
pub fn iceoryx2_prefix(domain: &str) -> Result<String, DomainError> {
    validate_domain(domain)?;
    let mut prefix = String::with_capacity(domain.len() + 1);
    prefix.push_str(domain);
    prefix.push(DOMAIN_SEPARATOR);
    Ok(prefix)
}
