//! Job ids are stable: the same spec gives the same ids on any machine and run,
//! any change to what a job trains gives another id, the grid's order does not.
use a3rnn_experiment::spec::Spec;
use a3rnn_experiment::sweep::grid;
use std::path::Path;

const TINY: &str = r#"
name = "tiny"
variants = ["a3rnn", "a2rnn"]
seeds = [0, 1]
epochs = 2
batch = 2
ckpt_every = 1
[data]
synthetic = { episodes = 4, ticks = 10, seed = 1 }
"#;

fn ids(text: &str) -> Vec<String> {
    grid(&Spec::parse(text, Path::new(".")).unwrap())
        .into_iter()
        .map(|j| j.id)
        .collect()
}

#[test]
fn job_ids_are_pinned_for_a_spec() {
    // Pinned: a change here means every existing sweep folder's ids move.
    assert_eq!(
        ids(TINY),
        [
            "a3rnn-s0-128f1193",
            "a3rnn-s1-cc423dfa",
            "a2rnn-s0-d5680029",
            "a2rnn-s1-03204a88"
        ]
    );
}

#[test]
fn ids_follow_what_a_job_trains_not_the_grids_order() {
    let base = ids(TINY);
    let swapped = ids(&TINY.replace(r#"["a3rnn", "a2rnn"]"#, r#"["a2rnn", "a3rnn"]"#));
    let mut a = base.clone();
    let mut b = swapped.clone();
    a.sort();
    b.sort();
    assert_eq!(a, b, "reordering the grid keeps every id");
    assert_ne!(base, swapped, "…but moves the indices");
    // The negative twin: each change to what a job trains changes every id.
    for (from, to) in [
        ("epochs = 2", "epochs = 3"),
        ("batch = 2", "batch = 1"),
        ("seed = 1 }", "seed = 2 }"),
        ("ckpt_every = 1", "ckpt_every = 2"),
        ("ckpt_every = 1", "ckpt_every = 1\n[recipe]\nalpha = 0.2"),
    ] {
        let other = ids(&TINY.replace(from, to));
        for (x, y) in base.iter().zip(&other) {
            assert_ne!(x, y, "{to}");
            assert_eq!(
                x[..x.len() - 8],
                y[..y.len() - 8],
                "{to}: same variant and seed prefix"
            );
        }
    }
    // The id hashes the recipe as written: the default `alpha = 0.1` written out is
    // another id (the README says so).
    assert_ne!(
        ids(&TINY.replace("ckpt_every = 1", "ckpt_every = 1\n[recipe]\nalpha = 0.1")),
        base
    );
}

#[test]
fn seeds_first_order_interleaves_the_variants_and_keeps_the_ids() {
    let seeds_first = TINY.replace("epochs = 2", "order = \"seeds\"\nepochs = 2");
    let jobs = grid(&Spec::parse(&seeds_first, Path::new(".")).unwrap());
    let order: Vec<(String, u64)> = jobs
        .iter()
        .map(|j| (j.variant.name().to_string(), j.seed))
        .collect();
    assert_eq!(
        order,
        [
            ("a3rnn".to_string(), 0),
            ("a2rnn".to_string(), 0),
            ("a3rnn".to_string(), 1),
            ("a2rnn".to_string(), 1)
        ]
    );
    assert!(jobs.iter().enumerate().all(|(k, j)| j.index == k));
    let mut a: Vec<String> = jobs.into_iter().map(|j| j.id).collect();
    let mut b = ids(TINY);
    a.sort();
    b.sort();
    assert_eq!(a, b, "the order is not part of what a job trains");
    let bad = TINY.replace("epochs = 2", "order = \"random\"\nepochs = 2");
    assert!(Spec::parse(&bad, Path::new(".")).is_err());
}
