//! Scoring a model on trial logs, as `handful evaluate` does: load the
//! model and the data, refuse data from the piles it trained on (such a
//! score is not held out), score every method ([`crate::evaluate`]) and
//! write the report ([`crate::plots`]). The one place that joins the
//! model, the scoring and the pictures, so that none of those three
//! needs another's caller.

use std::path::{Path, PathBuf};

use crate::evaluate::{evaluate, EvalSplit, Evaluation};
use crate::model::Model;
use crate::plots::write_report;
use crate::samples::{load_samples, Sample};

/// Loads the model in `model_dir` and scores it on the labelled trials of
/// `data` (those of `split`, by the model's own split fractions). Refused
/// when the trials scored share piles with the model's train or
/// validation split, unless `allow_overlap`: such a score is not held
/// out.
pub fn evaluate_model(
    model_dir: &Path,
    data: &[PathBuf],
    split: EvalSplit,
    allow_overlap: bool,
) -> anyhow::Result<(Evaluation, Model)> {
    use handful_recorder::dataset::{Split, SplitFractions};
    let model = Model::open(model_dir)?;
    let loaded = load_samples(data, model.card.object_kind, &mut |_, _, _| {})?;
    let [train, validation] = model.card.training.split;
    let f = SplitFractions { train, validation };
    let keep = |s: &Sample| match split {
        EvalSplit::All => true,
        EvalSplit::Train => s.split(f) == Split::Train,
        EvalSplit::Validation => s.split(f) == Split::Validation,
        EvalSplit::Test => s.split(f) == Split::Test,
    };
    let samples: Vec<_> = loaded.samples.into_iter().filter(keep).collect();
    if !allow_overlap {
        check_no_overlap(&model.card.training.piles, &samples)?;
    }
    let estimates = model.estimate_samples(&samples)?;
    let mut ev = evaluate(&estimates)?;
    ev.data = loaded.files;
    ev.problems = loaded.problems;
    Ok((ev, model))
}

/// Whether `pile` is one of a model card's training piles (`trained`,
/// sorted).
pub fn trained_on(trained: &[String], pile: &str) -> bool {
    trained.binary_search_by(|t| t.as_str().cmp(pile)).is_ok()
}

/// Refuses samples from piles the model trained or validated on.
pub fn check_no_overlap(trained: &[String], samples: &[Sample]) -> anyhow::Result<()> {
    let shared: std::collections::BTreeSet<&str> = samples
        .iter()
        .filter_map(|s| s.pile.as_deref())
        .filter(|p| trained_on(trained, p))
        .collect();
    if shared.is_empty() {
        return Ok(());
    }
    let some: Vec<&str> = shared.iter().take(3).copied().collect();
    let overlapping = samples
        .iter()
        .filter(|s| s.pile.as_deref().is_some_and(|p| shared.contains(p)))
        .count();
    anyhow::bail!(
        "{overlapping} of the {} trials to score come from {} piles the model trained or \
         validated on (e.g. {}): that score would not be held out. Score other piles (a \
         collection with another seed), --split test of the model's own data, or pass \
         --allow-overlap to score them anyway",
        samples.len(),
        shared.len(),
        some.join(", ")
    )
}

/// The report of an evaluation of the model in `model_dir`, into `dir`.
pub fn write_evaluation_report(
    model_dir: &Path,
    dir: &Path,
    ev: &Evaluation,
) -> anyhow::Result<()> {
    let model = Model::open(model_dir)?;
    write_report(dir, &model.card.name, ev, Some(&model.card))
        .map_err(|e| anyhow::anyhow!("writing the report to {}: {e}", dir.display()))
}
