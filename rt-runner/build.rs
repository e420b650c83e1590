//! Stamps the build with its git commit and whether the work tree was dirty, for
//! `rt-runner --version` and every log's metadata (`log::metadata`).
//!
//! Without git or a `.git` (a source tarball, a vendored copy) the commit is `unknown`,
//! unless `HALFCAR_GIT_COMMIT` (and optionally `HALFCAR_GIT_DIRTY=true|false`) is set by
//! whoever builds it. The script reruns when HEAD, the branch it points to, the index or
//! this crate's sources change, not on every build; an edit in another crate's files marks
//! the tree dirty at the next rerun.

// Allowed: a build script talks to cargo through stdout (`cargo:` lines), not through
// `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    if !out.status.success() {
        return None;
    }
    Some(String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

/// A path git prints (relative to the current directory, or absolute) as an absolute path.
fn absolute(p: &str) -> PathBuf {
    let p = Path::new(p);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir()
            .map(|d| d.join(p))
            .unwrap_or_default()
    }
}

/// Reruns the script when the git file `p` changes; a file that does not exist (a packed
/// ref, no packed-refs yet) is not watched, since cargo would then rerun on every build.
fn watch(p: Option<String>) {
    if let Some(p) = p.map(|p| absolute(&p)).filter(|p| p.exists()) {
        println!("cargo:rerun-if-changed={}", p.display());
    }
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=src");
    println!("cargo:rerun-if-changed=Cargo.toml");
    println!("cargo:rerun-if-env-changed=HALFCAR_GIT_COMMIT");
    println!("cargo:rerun-if-env-changed=HALFCAR_GIT_DIRTY");

    let from_env = std::env::var("HALFCAR_GIT_COMMIT")
        .ok()
        .filter(|c| !c.is_empty());
    let commit = from_env.clone().or_else(|| {
        git(&["rev-parse", "HEAD"])
            .filter(|c| c.len() == 40 && c.bytes().all(|b| b.is_ascii_hexdigit()))
    });
    let dirty = match (&from_env, &commit) {
        (Some(_), _) => std::env::var("HALFCAR_GIT_DIRTY").unwrap_or_else(|_| "unknown".into()),
        // --no-optional-locks: a status that refreshed (rewrote) the watched index would
        // make cargo rerun this script on the next build for nothing.
        (None, Some(_)) => match git(&[
            "--no-optional-locks",
            "status",
            "--porcelain",
            "--untracked-files=no",
        ]) {
            Some(s) if s.is_empty() => "false".into(),
            Some(_) => "true".into(),
            None => "unknown".into(),
        },
        (None, None) => "unknown".into(),
    };
    if from_env.is_none() && commit.is_some() {
        // In a worktree HEAD and the index live in its git dir, the branch refs in the
        // common one; a commit moves the ref (or packed-refs), a checkout moves HEAD.
        for args in [
            &["rev-parse", "--git-path", "HEAD"][..],
            &["rev-parse", "--git-path", "index"][..],
            &["rev-parse", "--git-path", "packed-refs"][..],
        ] {
            watch(git(args));
        }
        if let Some(reference) = git(&["symbolic-ref", "-q", "HEAD"]) {
            watch(git(&["rev-parse", "--git-path", &reference]));
        }
    }
    println!(
        "cargo:rustc-env=HALFCAR_GIT_COMMIT={}",
        commit.as_deref().unwrap_or("unknown")
    );
    println!("cargo:rustc-env=HALFCAR_GIT_DIRTY={dirty}");
}
