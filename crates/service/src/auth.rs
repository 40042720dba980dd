//! Bearer tokens (`--auth-token-file`): the tokens a server accepts and the check of a request's
//! `authorization: Bearer <token>` header.
//!
//! The file holds one token per line; blank lines and lines starting with `#` are ignored, and
//! surrounding whitespace is trimmed. Several tokens may be valid at once (to rotate them without a
//! restart of every client). A presented token is compared with **every** accepted token in
//! constant time ([`subtle::ConstantTimeEq`]), so the time of a refusal says nothing about how much of
//! a token was right (only, as usual, whether its length matches one).

use std::path::{Path, PathBuf};
use subtle::ConstantTimeEq;

/// The shortest token accepted in a token file: shorter ones are too easy to guess.
pub const MIN_TOKEN_CHARS: usize = 16;

/// Why a token file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    #[error("cannot read the token file {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the token file {} holds no token (one per line; `#` starts a comment)", path.display())]
    Empty { path: PathBuf },
    #[error(
        "the token file {} line {line}: a token must be at least {min} characters, got {chars}",
        path.display()
    )]
    TooShort {
        path: PathBuf,
        line: usize,
        chars: usize,
        min: usize,
    },
    #[error(
        "the token file {} line {line}: a token must be printable ASCII without spaces",
        path.display()
    )]
    BadCharacter { path: PathBuf, line: usize },
}

/// The bearer tokens a server accepts.
#[derive(Clone)]
pub struct Tokens(Vec<Vec<u8>>);

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the tokens themselves.
        write!(f, "Tokens({} accepted)", self.0.len())
    }
}

impl Tokens {
    /// Read a token file (see the module docs for its format).
    pub fn load(path: &Path) -> Result<Self, AuthError> {
        let text = std::fs::read_to_string(path).map_err(|source| AuthError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parse the text of a token file; `path` names it in the errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, AuthError> {
        let mut tokens = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let t = line.trim();
            if t.is_empty() || t.starts_with('#') {
                continue;
            }
            let line = i + 1;
            if !t.bytes().all(|b| b.is_ascii_graphic()) {
                return Err(AuthError::BadCharacter {
                    path: path.to_path_buf(),
                    line,
                });
            }
            if t.len() < MIN_TOKEN_CHARS {
                return Err(AuthError::TooShort {
                    path: path.to_path_buf(),
                    line,
                    chars: t.len(),
                    min: MIN_TOKEN_CHARS,
                });
            }
            tokens.push(t.as_bytes().to_vec());
        }
        if tokens.is_empty() {
            return Err(AuthError::Empty {
                path: path.to_path_buf(),
            });
        }
        Ok(Tokens(tokens))
    }

    /// How many tokens are accepted.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Never true: a token file holds at least one token.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Whether `token` is one of the accepted tokens (compared with all of them, in constant time).
    pub fn accepts(&self, token: &[u8]) -> bool {
        let mut any = subtle::Choice::from(0u8);
        for t in &self.0 {
            any |= t.as_slice().ct_eq(token);
        }
        any.into()
    }

    /// Check an `authorization` header value: `Bearer <token>` (the scheme in any case) with an
    /// accepted token.
    pub fn check_header(&self, value: Option<&[u8]>) -> Result<(), AuthFailure> {
        let value = value.ok_or(AuthFailure::Missing)?;
        let token = bearer(value).ok_or(AuthFailure::NotBearer)?;
        if self.accepts(token) {
            Ok(())
        } else {
            Err(AuthFailure::Rejected)
        }
    }
}

/// Why a request was not let in (the answer names it, never the token).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum AuthFailure {
    #[error("no `authorization: Bearer <token>` header")]
    Missing,
    #[error("the `authorization` header is not `Bearer <token>`")]
    NotBearer,
    #[error("the bearer token is not accepted")]
    Rejected,
}

/// The token of a `Bearer <token>` header value.
fn bearer(value: &[u8]) -> Option<&[u8]> {
    let (scheme, rest) = value.split_at_checked(6)?;
    if !scheme.eq_ignore_ascii_case(b"bearer") {
        return None;
    }
    let token = rest.strip_prefix(b" ")?.trim_ascii();
    (!token.is_empty()).then_some(token)
}

#[cfg(test)]
mod tests {
    use super::*;

    const A: &str = "0123456789abcdef-one";
    const B: &str = "0123456789abcdef-two";

    fn tokens() -> Tokens {
        let text = format!("# cell network tokens\n\n  {A}  \n{B}\n");
        Tokens::parse(&text, Path::new("t.txt")).unwrap()
    }

    #[test]
    fn a_file_holds_several_tokens_and_comments() {
        let t = tokens();
        assert_eq!(t.len(), 2);
        assert!(t.accepts(A.as_bytes()) && t.accepts(B.as_bytes()));
        assert!(!t.accepts(b"0123456789abcdef-thr"));
        assert!(!t.accepts(b""));
        assert!(!t.accepts(&A.as_bytes()[..10]));
        assert!(!format!("{t:?}").contains(A), "Debug prints a token");
    }

    #[test]
    fn the_header_must_be_bearer_with_an_accepted_token() {
        let t = tokens();
        assert_eq!(
            t.check_header(Some(format!("Bearer {A}").as_bytes())),
            Ok(())
        );
        assert_eq!(
            t.check_header(Some(format!("bearer {B}").as_bytes())),
            Ok(())
        );
        assert_eq!(t.check_header(None), Err(AuthFailure::Missing));
        assert_eq!(
            t.check_header(Some(format!("Basic {A}").as_bytes())),
            Err(AuthFailure::NotBearer)
        );
        assert_eq!(t.check_header(Some(b"Bearer")), Err(AuthFailure::NotBearer));
        assert_eq!(
            t.check_header(Some(b"Bearer 0123456789abcdef-six")),
            Err(AuthFailure::Rejected)
        );
    }

    #[test]
    fn bad_files_are_refused_with_the_line() {
        let p = Path::new("/etc/deft/tokens");
        let e = Tokens::parse("# only a comment\n\n", p).unwrap_err();
        assert!(matches!(e, AuthError::Empty { .. }), "{e}");
        let e = Tokens::parse(&format!("{A}\nshort\n"), p).unwrap_err();
        assert!(
            matches!(
                e,
                AuthError::TooShort {
                    line: 2,
                    chars: 5,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("/etc/deft/tokens line 2"), "{e}");
        let e = Tokens::parse("0123456789 abcdefgh\n", p).unwrap_err();
        assert!(matches!(e, AuthError::BadCharacter { line: 1, .. }), "{e}");
        let e = Tokens::load(Path::new("/nonexistent/tokens")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/tokens"), "{e}");
    }
}
