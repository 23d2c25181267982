//! Where the library keeps what it saves between processes (the pipeline
//! cache, the own BVH cache): `$XDG_CACHE_HOME/multihit`, else
//! `~/.cache/multihit`.

use std::path::PathBuf;

/// The folder, or None when neither variable is set.
pub(crate) fn cache_dir() -> Option<PathBuf> {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))?;
    Some(base.join("multihit"))
}

/// `MULTIHIT_NO_CACHE=1`: nothing is saved or loaded.
pub(crate) fn caches_off() -> bool {
    std::env::var("MULTIHIT_NO_CACHE").is_ok_and(|v| v == "1")
}
