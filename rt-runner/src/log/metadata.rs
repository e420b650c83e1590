//! What a log says about where it came from: the build (version, git commit, dirty tree),
//! the config's SHA-256, the host and kernel, the scheduling the loop obtained, and the
//! operator's `--tag key=value`s. [`run_metadata`] gathers them into the keys of the
//! `halfcar-hil` metadata record; `rt-runner --version` prints [`VERSION_LINE`].

use std::collections::BTreeMap;

use sha2::{Digest, Sha256};

use crate::rt::{format_cpu_list, ObtainedPolicy, RtObtained, StepOutcome};

/// The build's git commit (40 hex digits), or `unknown` when it was built without git.
pub const GIT_COMMIT: &str = env!("HALFCAR_GIT_COMMIT");
/// Whether the build's work tree had uncommitted changes: `true`, `false` or `unknown`.
pub const GIT_DIRTY: &str = env!("HALFCAR_GIT_DIRTY");
/// `rt-runner --version`'s text after the name: version, commit and tree state.
pub const VERSION_LINE: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (commit ",
    env!("HALFCAR_GIT_COMMIT"),
    ", dirty ",
    env!("HALFCAR_GIT_DIRTY"),
    ")"
);

/// The most `--tag`s a run takes.
pub const MAX_TAGS: usize = 32;
/// The longest tag key, bytes.
pub const MAX_TAG_KEY_LEN: usize = 32;
/// The longest tag value, bytes.
pub const MAX_TAG_VALUE_LEN: usize = 256;
/// Prefix of the tags' keys in the metadata record.
pub const TAG_PREFIX: &str = "tag.";

/// One `--tag key=value`: who ran it, on which specimen, for which test.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Tag {
    /// A letter, then letters, digits, `_`, `-` or `.`; at most [`MAX_TAG_KEY_LEN`].
    pub key: String,
    /// Any printable text (no control characters), 1 to [`MAX_TAG_VALUE_LEN`] bytes.
    pub value: String,
}

/// Why a `--tag` was refused; the message names the tag and what was expected.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum TagError {
    /// Not `key=value`, or the key or the value is malformed.
    #[error("`--tag {tag}`: {why}")]
    Malformed {
        /// The tag as given.
        tag: String,
        /// What was expected.
        why: String,
    },
    /// The same key twice.
    #[error("`--tag {key}=…` is given twice: each tag key may appear once")]
    Duplicate {
        /// The repeated key.
        key: String,
    },
    /// More than [`MAX_TAGS`].
    #[error("{count} `--tag`s given: at most {MAX_TAGS} are allowed")]
    TooMany {
        /// How many were given.
        count: usize,
    },
}

impl std::str::FromStr for Tag {
    type Err = TagError;

    /// Parses `key=value` (the first `=` splits), as `--tag` takes it.
    fn from_str(s: &str) -> Result<Tag, TagError> {
        let bad = |why: String| TagError::Malformed {
            tag: s.to_owned(),
            why,
        };
        let Some((key, value)) = s.split_once('=') else {
            return Err(bad("expected KEY=VALUE, e.g. operator=jdoe".into()));
        };
        let key_ok = key.len() <= MAX_TAG_KEY_LEN
            && key.starts_with(|c: char| c.is_ascii_alphabetic())
            && key
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"_-.".contains(&b));
        if !key_ok {
            return Err(bad(format!(
                "the key `{key}` must be a letter then letters, digits, `_`, `-` or `.`, \
                 at most {MAX_TAG_KEY_LEN} characters"
            )));
        }
        if value.is_empty() || value.len() > MAX_TAG_VALUE_LEN {
            return Err(bad(format!(
                "the value must be 1 to {MAX_TAG_VALUE_LEN} bytes, not {}",
                value.len()
            )));
        }
        if value.chars().any(char::is_control) {
            return Err(bad("the value must not contain control characters".into()));
        }
        Ok(Tag {
            key: key.to_owned(),
            value: value.to_owned(),
        })
    }
}

/// Checks a run's tags together (no key twice, at most [`MAX_TAGS`]) and returns them by
/// key.
///
/// # Errors
/// [`TagError::Duplicate`] naming the key, [`TagError::TooMany`].
pub fn check_tags(tags: &[Tag]) -> Result<BTreeMap<String, String>, TagError> {
    if tags.len() > MAX_TAGS {
        return Err(TagError::TooMany { count: tags.len() });
    }
    let mut out = BTreeMap::new();
    for t in tags {
        if out.insert(t.key.clone(), t.value.clone()).is_some() {
            return Err(TagError::Duplicate { key: t.key.clone() });
        }
    }
    Ok(out)
}

/// The SHA-256 of `bytes`, as 64 lowercase hex digits.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// `uname(2)`: node name, kernel release, kernel version, machine; empty strings if it fails.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Uname {
    /// The host name (`uname -n`).
    pub nodename: String,
    /// The kernel release (`uname -r`).
    pub release: String,
    /// The kernel build (`uname -v`), which says e.g. `PREEMPT_RT`.
    pub version: String,
    /// The hardware (`uname -m`).
    pub machine: String,
}

impl Uname {
    /// Reads it from the kernel.
    pub fn read() -> Uname {
        // SAFETY: an all-zero utsname is a valid out-argument.
        let mut u: libc::utsname = unsafe { std::mem::zeroed() };
        // SAFETY: valid out-pointer to an owned utsname.
        if unsafe { libc::uname(&mut u) } != 0 {
            return Uname::default();
        }
        let text = |field: &[libc::c_char]| {
            let bytes: Vec<u8> = field
                .iter()
                .take_while(|&&c| c != 0)
                .map(|&c| c as u8)
                .collect();
            String::from_utf8_lossy(&bytes).into_owned()
        };
        Uname {
            nodename: text(&u.nodename),
            release: text(&u.release),
            version: text(&u.version),
            machine: text(&u.machine),
        }
    }
}

/// The metadata keys of a run: build, config hash, host, scheduling obtained, tags.
///
/// `config_text` is the config as read (its hash is that of the file's bytes); `tags` come
/// from [`check_tags`].
pub fn run_metadata(
    config_text: &str,
    rt: &RtObtained,
    tags: &BTreeMap<String, String>,
) -> BTreeMap<String, String> {
    let uname = Uname::read();
    let mut md: BTreeMap<String, String> = [
        ("version", env!("CARGO_PKG_VERSION").to_owned()),
        ("git_commit", GIT_COMMIT.to_owned()),
        ("git_dirty", GIT_DIRTY.to_owned()),
        ("config_sha256", sha256_hex(config_text.as_bytes())),
        ("host", uname.nodename),
        ("kernel", uname.release),
        ("kernel_version", uname.version),
        ("machine", uname.machine),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    md.extend(sched_metadata(rt));
    for (k, v) in tags {
        md.insert(format!("{TAG_PREFIX}{k}"), v.clone());
    }
    md
}

/// The `sched.*` keys: the policy and its parameters as the kernel reports them, memory
/// locking and the CPU affinity.
fn sched_metadata(rt: &RtObtained) -> Vec<(String, String)> {
    let mut out = vec![
        ("sched.policy_requested", rt.requested.to_string()),
        ("sched.policy", rt.policy.to_string()),
        ("sched.realtime", rt.is_realtime().to_string()),
        ("sched.priority", rt.policy.priority().to_string()),
    ];
    if let ObtainedPolicy::Deadline {
        runtime_ns,
        deadline_ns,
        period_ns,
    } = rt.policy
    {
        out.push(("sched.deadline_runtime_ns", runtime_ns.to_string()));
        out.push(("sched.deadline_deadline_ns", deadline_ns.to_string()));
        out.push(("sched.deadline_period_ns", period_ns.to_string()));
    }
    let locked = match &rt.memory_locked {
        StepOutcome::Done => "true".to_owned(),
        StepOutcome::NotRequested => "false (not requested)".to_owned(),
        StepOutcome::Failed(why) => format!("false ({why})"),
    };
    out.push(("sched.memory_locked", locked));
    let affinity = rt
        .affinity
        .as_deref()
        .map_or_else(|| "unknown".to_owned(), format_cpu_list);
    out.push(("sched.affinity", affinity));
    if !rt.fallbacks.is_empty() {
        out.push(("sched.fallbacks", rt.fallbacks.join("; ")));
    }
    out.into_iter().map(|(k, v)| (k.to_owned(), v)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_parse_and_bad_ones_name_the_tag() {
        let t: Tag = "test-id=T-17 a=b".parse().unwrap();
        assert_eq!((t.key.as_str(), t.value.as_str()), ("test-id", "T-17 a=b"));
        for bad in [
            "operator", "=x", "1op=x", "op er=x", "op=", "op=a\tb", "é=x",
        ] {
            let e = bad.parse::<Tag>().unwrap_err().to_string();
            assert!(e.starts_with(&format!("`--tag {bad}`: ")), "{e}");
        }
        let long = format!("k={}", "v".repeat(MAX_TAG_VALUE_LEN + 1));
        assert!(long.parse::<Tag>().is_err());
        let key = format!("{}=v", "k".repeat(MAX_TAG_KEY_LEN + 1));
        assert!(key.parse::<Tag>().is_err());
        let twice: Vec<Tag> = ["a=1", "b=2", "a=3"]
            .iter()
            .map(|s| s.parse().unwrap())
            .collect();
        assert_eq!(
            check_tags(&twice).unwrap_err(),
            TagError::Duplicate { key: "a".into() }
        );
    }

    #[test]
    fn sha256_matches_the_standard_test_vector() {
        // FIPS 180-2, appendix B.1.
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
