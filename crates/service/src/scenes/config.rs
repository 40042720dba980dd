//! The scene store's `deft serve` flags (flattened into `ServeConfig`) and their checks: which
//! backend (`--scene-store memory | dir | redis`), and for `redis` where it is and how to reach it.

use std::path::{Path, PathBuf};

/// Which scene store holds the stored scenes (PutScene).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StoreKind {
    /// In this process's memory: nothing installed, lost at exit, one replica only.
    Memory,
    /// In memory and in `--scene-dir` (one file per scene): kept over restarts, one replica only.
    Dir,
    /// In a shared Redis 7 (`--scene-store-url`): every replica sees every scene.
    Redis,
}

/// The scene store's flags.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct SceneStoreFlags {
    /// Where stored scenes live: `memory` (default), `dir` (`--scene-dir`; the default when
    /// `--scene-dir` is given) or `redis` (shared by every replica, `--scene-store-url`).
    #[arg(long = "scene-store", env = "DEFT_SCENE_STORE", value_enum)]
    pub kind: Option<StoreKind>,
    /// The Redis of `--scene-store redis`: `redis://host:6379/0`, or `rediss://…` for TLS.
    #[arg(long = "scene-store-url", env = "DEFT_SCENE_STORE_URL")]
    pub url: Option<String>,
    /// A file holding the Redis password (a mounted Secret; trailing newline ignored). A password in
    /// the URL is refused: it would show in the process list and the logs.
    #[arg(
        long = "scene-store-password-file",
        env = "DEFT_SCENE_STORE_PASSWORD_FILE"
    )]
    pub password_file: Option<PathBuf>,
    /// A Redis ACL user name (with `--scene-store-password-file`).
    #[arg(long = "scene-store-user", env = "DEFT_SCENE_STORE_USER")]
    pub user: Option<String>,
    /// PEM CA certificate(s) that sign the Redis server's certificate (`rediss://`; default: the
    /// system's roots).
    #[arg(long = "scene-store-ca", env = "DEFT_SCENE_STORE_CA")]
    pub ca_file: Option<PathBuf>,
    /// The prefix of every key (one Redis may hold several cells' scenes): keys are
    /// `{PREFIX}:scene:<id>`, `{PREFIX}:ids`, `{PREFIX}:gen` (one hash slot).
    #[arg(
        long = "scene-store-prefix",
        env = "DEFT_SCENE_STORE_PREFIX",
        default_value = "deft"
    )]
    pub prefix: String,
}

/// A scene-store flag set that does not hold together.
#[derive(Debug, thiserror::Error)]
pub enum StoreConfigError {
    #[error("--scene-store dir needs --scene-dir")]
    DirWithoutPath,
    #[error("--scene-dir is the `dir` store's: it does not go with --scene-store {0}")]
    PathWithout(&'static str),
    #[error("--scene-store redis needs --scene-store-url (redis://host:6379 or rediss://…)")]
    RedisWithoutUrl,
    #[error("--scene-store-{0} is the `redis` store's: give --scene-store redis")]
    RedisFlagWithout(&'static str),
    #[error("--scene-store-url `{url}`: {reason}")]
    BadUrl { url: String, reason: String },
    #[error("--scene-store-prefix `{0}`: 1 to 64 characters of A-Z a-z 0-9 . _ -")]
    BadPrefix(String),
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// How to reach the shared store (checked, secrets read).
#[derive(Clone)]
pub struct RedisTarget {
    /// The URL without credentials (what logs and errors show).
    pub url: String,
    pub user: Option<String>,
    pub password: Option<String>,
    /// PEM roots for `rediss://`.
    pub ca_pem: Option<Vec<u8>>,
    pub prefix: String,
}

impl std::fmt::Debug for RedisTarget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RedisTarget")
            .field("url", &self.url)
            .field("user", &self.user)
            .field("password", &self.password.as_ref().map(|_| "<set>"))
            .field("ca_pem", &self.ca_pem.as_ref().map(Vec::len))
            .field("prefix", &self.prefix)
            .finish()
    }
}

/// The store the flags ask for.
#[derive(Debug, Clone)]
pub enum StoreChoice {
    Memory,
    Dir(PathBuf),
    Redis(RedisTarget),
}

fn read(path: &Path) -> Result<Vec<u8>, StoreConfigError> {
    std::fs::read(path).map_err(|source| StoreConfigError::Read {
        path: path.to_path_buf(),
        source,
    })
}

impl SceneStoreFlags {
    /// The store chosen by these flags and `--scene-dir`; an error names the flag.
    pub fn choice(&self, scene_dir: Option<&Path>) -> Result<StoreChoice, StoreConfigError> {
        let kind = self.kind.unwrap_or(match scene_dir {
            Some(_) => StoreKind::Dir,
            None => StoreKind::Memory,
        });
        if kind != StoreKind::Redis {
            let set = [
                ("url", self.url.is_some()),
                ("password-file", self.password_file.is_some()),
                ("user", self.user.is_some()),
                ("ca", self.ca_file.is_some()),
            ];
            if let Some((flag, _)) = set.iter().find(|(_, s)| *s) {
                return Err(StoreConfigError::RedisFlagWithout(flag));
            }
        }
        match (kind, scene_dir) {
            (StoreKind::Memory, None) => Ok(StoreChoice::Memory),
            (StoreKind::Dir, Some(d)) => Ok(StoreChoice::Dir(d.to_path_buf())),
            (StoreKind::Dir, None) => Err(StoreConfigError::DirWithoutPath),
            (StoreKind::Memory, Some(_)) => Err(StoreConfigError::PathWithout("memory")),
            (StoreKind::Redis, Some(_)) => Err(StoreConfigError::PathWithout("redis")),
            (StoreKind::Redis, None) => self.redis().map(StoreChoice::Redis),
        }
    }

    fn redis(&self) -> Result<RedisTarget, StoreConfigError> {
        let url = self.url.clone().ok_or(StoreConfigError::RedisWithoutUrl)?;
        let bad = |reason: &str| StoreConfigError::BadUrl {
            url: crate::error::echo(&url).into_owned(),
            reason: reason.into(),
        };
        let rest = url
            .strip_prefix("redis://")
            .or_else(|| url.strip_prefix("rediss://"))
            .ok_or_else(|| bad("must begin with redis:// or rediss:// (TLS)"))?;
        let authority = rest.split('/').next().unwrap_or_default();
        if authority.contains('@') {
            return Err(bad(
                "holds credentials: give them by --scene-store-user / --scene-store-password-file",
            ));
        }
        if authority.is_empty() {
            return Err(bad("names no host"));
        }
        if self.ca_file.is_some() && !url.starts_with("rediss://") {
            return Err(bad("--scene-store-ca needs a rediss:// (TLS) URL"));
        }
        redis::Client::open(url.as_str()).map_err(|e| bad(&e.to_string()))?;
        let p = &self.prefix;
        if p.is_empty()
            || p.len() > 64
            || !p
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b))
        {
            return Err(StoreConfigError::BadPrefix(
                crate::error::echo(p).into_owned(),
            ));
        }
        let password = match &self.password_file {
            Some(path) => {
                let text = String::from_utf8_lossy(&read(path)?).into_owned();
                Some(text.trim_end_matches(['\n', '\r']).to_string())
            }
            None => None,
        };
        Ok(RedisTarget {
            url: url.clone(),
            user: self.user.clone(),
            password,
            ca_pem: self.ca_file.as_deref().map(read).transpose()?,
            prefix: p.clone(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flags(kind: Option<StoreKind>, url: Option<&str>) -> SceneStoreFlags {
        SceneStoreFlags {
            kind,
            url: url.map(str::to_string),
            prefix: "deft".into(),
            ..SceneStoreFlags::default()
        }
    }

    #[test]
    fn the_flags_pick_one_store_and_name_what_does_not_fit() {
        let dir = Path::new("/tmp/scenes");
        assert!(matches!(
            flags(None, None).choice(None),
            Ok(StoreChoice::Memory)
        ));
        assert!(matches!(
            flags(None, None).choice(Some(dir)),
            Ok(StoreChoice::Dir(_))
        ));
        let e = |f: SceneStoreFlags, d| f.choice(d).unwrap_err().to_string();
        assert_eq!(
            e(flags(Some(StoreKind::Dir), None), None),
            "--scene-store dir needs --scene-dir"
        );
        assert!(e(flags(Some(StoreKind::Redis), None), None).contains("--scene-store-url"));
        assert!(
            e(flags(None, Some("redis://h")), None)
                .contains("--scene-store-url is the `redis` store's")
        );
        assert!(
            e(flags(Some(StoreKind::Redis), Some("redis://h")), Some(dir))
                .contains("does not go with --scene-store redis")
        );
        assert!(
            e(flags(Some(StoreKind::Redis), Some("http://h")), None)
                .contains("must begin with redis://")
        );
        assert!(
            e(
                flags(Some(StoreKind::Redis), Some("redis://:pw@h:6379")),
                None
            )
            .contains("holds credentials")
        );
        let mut f = flags(Some(StoreKind::Redis), Some("redis://h:6379/2"));
        f.prefix = "a b".into();
        assert!(e(f.clone(), None).contains("--scene-store-prefix `a b`"));
        f.prefix = "cell-7".into();
        let Ok(StoreChoice::Redis(t)) = f.choice(None) else {
            panic!("not redis")
        };
        assert_eq!(
            (t.url.as_str(), t.prefix.as_str()),
            ("redis://h:6379/2", "cell-7")
        );
        f.password_file = Some("/nonexistent/pw".into());
        assert!(e(f, None).contains("cannot read /nonexistent/pw"));
    }
}
