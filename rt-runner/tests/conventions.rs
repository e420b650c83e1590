//! What users expect of a command-line tool (issue 23, "Conventions users expect"): shell
//! completions (`rt-runner completions SHELL`) and manual pages (`rt-runner manpage`),
//! both generated from the clap definition so that they name every subcommand.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use clap::CommandFactory as _;

fn rt_runner(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args(args)
        .output()
        .expect("spawn rt-runner")
}

/// The visible subcommands as the CLI defines them, checked against a few that must be
/// there so that an empty list cannot pass.
fn subcommands() -> Vec<String> {
    let names: Vec<String> = rt_runner::cli::Cli::command()
        .get_subcommands()
        .filter(|s| !s.is_hide_set())
        .map(|s| s.get_name().to_string())
        .collect();
    for must in [
        "run",
        "report",
        "study",
        "tune",
        "rig-sim",
        "completions",
        "manpage",
        "schema",
    ] {
        assert!(names.iter().any(|n| n == must), "no `{must}` in {names:?}");
    }
    names
}

fn stdout(out: Output, what: &str) -> String {
    assert!(out.status.success(), "{what}: {out:?}");
    assert!(out.stderr.is_empty(), "{what} wrote to stderr: {out:?}");
    String::from_utf8(out.stdout).unwrap_or_else(|e| panic!("{what}: not UTF-8: {e}"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "rt-runner-conventions-{}-{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn bash_completion_parses_and_completes_every_subcommand() {
    let script = stdout(rt_runner(&["completions", "bash"]), "completions bash");
    let dir = scratch("bash");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("rt-runner.bash");
    std::fs::write(&file, &script).unwrap();
    let syntax = Command::new("bash")
        .arg("-n")
        .arg(&file)
        .output()
        .expect("bash");
    assert!(
        syntax.status.success(),
        "bash -n rejects the script: {syntax:?}"
    );

    // Source it and ask it, as bash does on TAB after `rt-runner `.
    let probe = format!(
        "source {f}; COMP_WORDS=(rt-runner ''); COMP_CWORD=1; COMP_LINE='rt-runner '; \
         COMP_POINT=10; f=$(complete -p rt-runner | sed -E 's/.*-F ([^ ]+).*/\\1/'); \
         \"$f\" rt-runner '' rt-runner; printf '%s\\n' \"${{COMPREPLY[@]}}\"",
        f = file.display()
    );
    let offered = stdout(
        Command::new("bash").arg("-c").arg(&probe).output().unwrap(),
        "bash probe",
    );
    let offered: Vec<&str> = offered.lines().collect();
    for sub in subcommands() {
        assert!(
            offered.contains(&sub.as_str()),
            "bash completion does not offer `{sub}`: {offered:?}"
        );
    }
    // A subcommand's own flags complete too (`run --arm`).
    assert!(
        script.contains("--arm"),
        "no `--arm` in the bash completion"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn every_shell_gets_a_completion_script_and_an_unknown_one_is_refused() {
    for shell in ["bash", "zsh", "fish", "elvish", "powershell"] {
        let script = stdout(rt_runner(&["completions", shell]), shell);
        for sub in subcommands() {
            assert!(
                script.contains(&sub),
                "the {shell} completion does not name `{sub}`"
            );
        }
    }
    let out = rt_runner(&["completions", "tcsh"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("tcsh") && err.contains("bash"), "{err}");
}

/// The roff source's `.TH` title and the subcommands its SUBCOMMANDS section lists.
fn title_and_subcommands(roff: &str) -> (String, Vec<String>) {
    let title = roff
        .lines()
        .find_map(|l| l.strip_prefix(".TH "))
        .unwrap_or_else(|| panic!("no .TH line in\n{roff}"))
        .to_string();
    // clap_mangen lists each subcommand as `.TP` then `rt\-runner\-NAME(1)` (roff escapes
    // every `-`).
    let subs = roff
        .lines()
        .map(|l| l.replace("\\-", "-"))
        .filter_map(|l| {
            l.strip_prefix("rt-runner-")
                .and_then(|n| n.strip_suffix("(1)"))
                .map(str::to_string)
        })
        .collect();
    (title, subs)
}

/// `man -l` renders the page to plain text (no pager, no hyphenation noise), or `None`
/// where man is not installed.
fn man_render(page: &Path) -> Option<String> {
    let out = Command::new("man")
        .arg("-l")
        .arg(page)
        .env("MANPAGER", "cat")
        .env("MANWIDTH", "100")
        .env("LC_ALL", "C.UTF-8")
        .output()
        .ok()?;
    assert!(
        out.status.success(),
        "man -l {} fails: {out:?}",
        page.display()
    );
    let warnings = String::from_utf8_lossy(&out.stderr);
    assert!(
        !warnings.contains("warning"),
        "man -l {}: {warnings}",
        page.display()
    );
    Some(String::from_utf8_lossy(&out.stdout).into_owned())
}

#[test]
fn the_manpage_on_stdout_is_the_top_page_and_lists_every_subcommand() {
    let roff = stdout(rt_runner(&["manpage"]), "manpage");
    let (title, listed) = title_and_subcommands(&roff);
    assert!(title.starts_with("rt-runner 1"), ".TH {title}");
    let mut expected = subcommands();
    expected.sort();
    let mut listed = listed;
    listed.sort();
    assert_eq!(listed, expected, "the SUBCOMMANDS section");

    let dir = scratch("stdout");
    std::fs::create_dir_all(&dir).unwrap();
    let page = dir.join("rt-runner.1");
    std::fs::write(&page, &roff).unwrap();
    if let Some(text) = man_render(&page) {
        assert!(text.contains("NAME") && text.contains("SYNOPSIS"), "{text}");
        for sub in &expected {
            assert!(
                text.contains(&format!("rt-runner-{sub}(1)")),
                "man shows no {sub}:\n{text}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn manpage_out_writes_one_rendering_page_per_subcommand() {
    let dir = scratch("out").join("man1");
    let out = rt_runner(&["manpage", "--out", dir.to_str().unwrap()]);
    let said = stdout(out, "manpage --out");
    assert!(said.contains(&dir.display().to_string()), "{said}");

    let mut pages: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    pages.sort();
    let mut expected: Vec<String> = subcommands()
        .iter()
        .map(|s| format!("rt-runner-{s}.1"))
        .collect();
    // study's own subcommand (`study merge`) gets its page too.
    expected.push("rt-runner-study-merge.1".into());
    expected.push("rt-runner.1".into());
    expected.sort();
    assert_eq!(
        pages, expected,
        "no temporary file left behind, no hidden command's page"
    );

    let run = std::fs::read_to_string(dir.join("rt-runner-run.1")).unwrap();
    let (title, _) = title_and_subcommands(&run);
    assert!(title.starts_with("rt-runner-run 1"), ".TH {title}");
    assert!(run.contains("\\-\\-arm"), "the run page documents --arm");
    if let Some(text) = man_render(&dir.join("rt-runner-run.1")) {
        assert!(
            text.contains("--arm") && text.contains("rt-runner run"),
            "{text}"
        );
    }
    let _ = std::fs::remove_dir_all(dir.parent().unwrap());
}

#[test]
fn manpage_out_that_cannot_be_a_directory_is_refused_naming_it() {
    let dir = scratch("file");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("not-a-dir");
    std::fs::write(&file, "keep me").unwrap();
    let out = rt_runner(&["manpage", "--out", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--out") && err.contains(&file.display().to_string()),
        "{err}"
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me");
    let _ = std::fs::remove_dir_all(&dir);
}
