//! `deft eval`: the evaluation programs, one subcommand each —
//!
//! - `deft eval pairs` ([`pairs`], also `deft eval` without a subcommand): failure conditions ×
//!   start–goal pairs, every planner validated at 5 s and 10 s, ID/OOD (EVALUATION.md);
//! - `deft eval scenes` ([`scenes`]): the scene benchmark, certified pairs in seeded scenes;
//! - `deft eval tasks` ([`tasks`]): the Table II tasks as sequences on randomised instances;
//! - `deft eval views` ([`views`]): failing trials of a `pairs` run planned again and drawn (3D view).
//!
//! The older flat spellings `deft eval --scenes FAMILIES …` and `deft eval --preset P --instances N …`
//! still run `scenes` and `tasks` ([`legacy_argv`]).

pub mod common;
pub mod pairs;
pub mod scenes;
pub mod tasks;
pub mod views;

use std::ffi::OsString;
use std::process::ExitCode;

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    pub command: Option<EvalCommand>,
    /// Without a subcommand: the flags of `deft eval pairs`.
    #[command(flatten)]
    pub pairs: pairs::Args,
}

#[derive(clap::Subcommand)]
pub enum EvalCommand {
    /// Conditions × start–goal pairs (the default): drawn or preset failure conditions, pairs of both
    /// tasks, every planner validated at 5 s and 10 s, ID/OOD; one JSONL line per trial.
    Pairs(pairs::Args),
    /// The scene benchmark: per family seeded scenes × certified pairs, each planner in the scene;
    /// one JSONL line per trial.
    Scenes(scenes::Args),
    /// The Table II tasks (drawer, erasing, pick_place) as sequences on randomised instances; one
    /// JSONL line per instance; exit 0 when every instance succeeded, 1 otherwise.
    Tasks(tasks::Args),
    /// Failing trials of a `pairs` run planned again from their seeds, checked against their lines,
    /// and drawn: one 3D view (HTML) each and `views.json` for the report; exit 0 when every trial
    /// reproduced, 1 otherwise.
    Views(views::Args),
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.command {
        None => pairs::run(args.pairs),
        Some(EvalCommand::Pairs(a)) => pairs::run(a),
        Some(EvalCommand::Scenes(a)) => scenes::run(a),
        Some(EvalCommand::Tasks(a)) => tasks::run(a),
        Some(EvalCommand::Views(a)) => views::run(a),
    }
}

/// The command line with the flat spellings of `deft eval` rewritten to their subcommands: without a
/// subcommand, `--scenes FAMILIES` (or `--scenes=FAMILIES`) runs `deft eval scenes --families
/// FAMILIES`, and `--instances N` runs `deft eval tasks`; every other flag is kept as given.
pub fn legacy_argv(argv: Vec<OsString>) -> Vec<OsString> {
    let is_eval = argv.get(1).is_some_and(|a| a == "eval");
    let has_subcommand = argv.get(2).is_some_and(|a| {
        ["pairs", "scenes", "tasks", "views", "help"]
            .iter()
            .any(|s| a == *s)
    });
    if !is_eval || has_subcommand {
        return argv;
    }
    let flag = |name: &str| {
        argv[2..].iter().any(|a| {
            let a = a.to_string_lossy();
            a == name || a.starts_with(&format!("{name}="))
        })
    };
    let (sub, rename) = if flag("--scenes") {
        ("scenes", true)
    } else if flag("--instances") {
        ("tasks", false)
    } else {
        return argv;
    };
    let mut out: Vec<OsString> = argv[..2].to_vec();
    out.push(sub.into());
    for a in &argv[2..] {
        let s = a.to_string_lossy();
        if rename && s == "--scenes" {
            out.push("--families".into());
        } else if let (true, Some(v)) = (rename, s.strip_prefix("--scenes=")) {
            out.push(format!("--families={v}").into());
        } else {
            out.push(a.clone());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::legacy_argv;
    use std::ffi::OsString;

    fn argv(s: &str) -> Vec<OsString> {
        s.split_whitespace().map(OsString::from).collect()
    }

    #[test]
    fn flat_spellings_become_subcommands_and_others_stay() {
        assert_eq!(
            legacy_argv(argv("deft eval --scenes wall --pairs 2")),
            argv("deft eval scenes --families wall --pairs 2")
        );
        assert_eq!(
            legacy_argv(argv("deft eval --quiet --scenes=all")),
            argv("deft eval scenes --quiet --families=all")
        );
        assert_eq!(
            legacy_argv(argv("deft eval --preset drawer --instances 3")),
            argv("deft eval tasks --preset drawer --instances 3")
        );
        for kept in [
            "deft eval --quick",
            "deft eval scenes --families wall",
            "deft eval tasks --preset drawer --instances 3",
            "deft plan --scenes x",
        ] {
            assert_eq!(legacy_argv(argv(kept)), argv(kept), "{kept}");
        }
    }
}
