//! The workspace's layering (ARCHITECTURE.md, "Crates"): every crate depends only on crates of a lower
//! layer, read from the crates' own manifests, so a new `deft-*` dependency that points up or sideways
//! fails here (cargo itself already refuses a cycle).

use std::collections::BTreeMap;
use std::path::Path;

/// The layers, bottom first.
const LAYERS: &[&[&str]] = &[
    &["deft-core"],
    &["deft-classical", "deft-diffusion", "deft-view"],
    &["deft-planning"],
    &["deft-service", "deft-bench"],
    &["deft-cli"],
];

fn layer_of(name: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&name))
}

/// The `deft-*` names in a manifest's `[dependencies]` and `[build-dependencies]` (dev-dependencies
/// are the tests' business).
fn deft_dependencies(manifest: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_deps = false;
    for line in manifest.lines() {
        let t = line.trim();
        if t.starts_with('[') {
            in_deps = t == "[dependencies]" || t == "[build-dependencies]";
            continue;
        }
        if in_deps
            && let Some(name) = t.split('=').next().map(str::trim)
            && name.starts_with("deft-")
        {
            out.push(name.to_string());
        }
    }
    out
}

fn manifests() -> BTreeMap<String, String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("crates");
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(&root).expect("crates/") {
        let dir = entry.expect("entry").path();
        let text = std::fs::read_to_string(dir.join("Cargo.toml")).expect("a crate manifest");
        let name = text
            .lines()
            .find_map(|l| l.strip_prefix("name = "))
            .expect("a package name")
            .trim_matches('"')
            .to_string();
        out.insert(name, text);
    }
    out
}

#[test]
fn every_crate_is_in_a_layer_and_depends_only_on_lower_layers() {
    let manifests = manifests();
    let listed: usize = LAYERS.iter().map(|l| l.len()).sum();
    assert_eq!(manifests.len(), listed, "crates: {:?}", manifests.keys());
    for (name, text) in &manifests {
        let own = layer_of(name).unwrap_or_else(|| panic!("{name} is in no layer of LAYERS"));
        for dep in deft_dependencies(text) {
            let theirs =
                layer_of(&dep).unwrap_or_else(|| panic!("{name} depends on unknown {dep}"));
            assert!(
                theirs < own,
                "{name} (layer {own}) depends on {dep} (layer {theirs}): only lower layers"
            );
        }
    }
}

#[test]
fn the_layer_check_reads_dependencies() {
    // The parser finds an upward edge when one is written (so the test above can fail).
    let deps = deft_dependencies(
        "[package]\nname = \"deft-core\"\n\n[dependencies]\ndeft-planning = { path = \"../planning\" }\nserde = \"1\"\n\n[dev-dependencies]\ndeft-cli = { path = \"../cli\" }\n",
    );
    assert_eq!(deps, vec!["deft-planning".to_string()]);
    assert!(layer_of("deft-planning") > layer_of("deft-core"));
}
