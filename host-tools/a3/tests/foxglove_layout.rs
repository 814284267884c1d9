//! The Foxglove layout shipped with the project (`docs/foxglove-layout.json`, named by
//! `scripts/run.sh`) shows only channels a recorded session has: every topic it names is
//! a channel of the committed session fixture, and every panel of its tree is configured.
use std::collections::BTreeSet;
use std::path::PathBuf;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Topics a layout config names: image topics, annotation topics, plot and raw-message paths.
fn topics(v: &serde_json::Value, out: &mut BTreeSet<String>) {
    let topic_of = |p: &str| p.split('.').next().unwrap_or(p).to_string();
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                match (k.as_str(), x) {
                    ("imageTopic", serde_json::Value::String(t)) => {
                        out.insert(t.clone());
                    }
                    ("annotations", serde_json::Value::Object(a)) => {
                        out.extend(a.keys().cloned());
                    }
                    ("value" | "topicPath", serde_json::Value::String(p)) => {
                        out.insert(topic_of(p));
                    }
                    _ => topics(x, out),
                }
            }
        }
        serde_json::Value::Array(a) => a.iter().for_each(|x| topics(x, out)),
        _ => {}
    }
}

fn panels(v: &serde_json::Value, out: &mut Vec<String>) {
    match v {
        serde_json::Value::String(id) => out.push(id.clone()),
        serde_json::Value::Object(m) => {
            for k in ["first", "second"] {
                if let Some(x) = m.get(k) {
                    panels(x, out);
                }
            }
        }
        _ => {}
    }
}

#[test]
fn the_layout_names_only_channels_a_session_records() {
    let layout: serde_json::Value =
        serde_json::from_slice(&std::fs::read(repo().join("docs/foxglove-layout.json")).unwrap())
            .unwrap();
    let mut named = BTreeSet::new();
    topics(&layout["configById"], &mut named);
    let bytes = std::fs::read(repo().join("tests/fixtures/session-default.mcap")).unwrap();
    let recorded: BTreeSet<String> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap().channel.topic.clone())
        .collect();
    assert!(named.contains("/camera/agentview") && named.contains("/attention"));
    let missing: Vec<_> = named.difference(&recorded).collect();
    assert!(
        missing.is_empty(),
        "the layout names topics no session has: {missing:?}"
    );
    let mut ids = Vec::new();
    panels(&layout["layout"], &mut ids);
    assert_eq!(ids.len(), layout["configById"].as_object().unwrap().len());
    for id in ids {
        assert!(
            layout["configById"].get(&id).is_some(),
            "panel {id} has no config"
        );
    }
    let run = std::fs::read_to_string(repo().join("scripts/run.sh")).unwrap();
    assert!(
        run.contains("docs/foxglove-layout.json"),
        "run.sh names the layout"
    );
}
