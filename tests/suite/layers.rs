//! The layers are crates (ARCHITECTURE.md, "Layers"): each depends only on those below it, so a
//! backwards import does not compile. This pins which layer each may use, read from the
//! manifests, so a new dependency upward is a failing test, not a quiet change of shape.

use std::path::Path;

/// (crate folder, its package name, the aptrial crates it may depend on), bottom up.
const LAYERS: [(&str, &str, &[&str]); 4] = [
    ("crates/core", "aptrial-core", &[]),
    ("crates/gpu", "aptrial-gpu", &["aptrial-core"]),
    ("crates/run", "aptrial-run", &["aptrial-core", "aptrial-gpu"]),
    ("crates/design", "aptrial-design", &["aptrial-core", "aptrial-run"]),
];

/// The package name and the aptrial crates among the normal dependencies of a manifest.
fn manifest(dir: &Path) -> (String, Vec<String>) {
    let text = std::fs::read_to_string(dir.join("Cargo.toml")).unwrap();
    let m: toml::Table = toml::from_str(&text).unwrap();
    let name = m["package"]["name"].as_str().unwrap().to_string();
    let mut deps: Vec<String> = m
        .get("dependencies")
        .and_then(|d| d.as_table())
        .map(|d| d.keys().filter(|k| k.starts_with("aptrial")).cloned().collect())
        .unwrap_or_default();
    deps.sort();
    (name, deps)
}

#[test]
fn each_layer_depends_only_on_the_layers_below() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let ws: toml::Table = toml::from_str(&std::fs::read_to_string(root.join("Cargo.toml")).unwrap()).unwrap();
    let members: Vec<&str> =
        ws["workspace"]["members"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    assert_eq!(members, LAYERS.map(|l| l.0), "every layer is a member, in order");
    for (i, (dir, name, allowed)) in LAYERS.iter().enumerate() {
        let (got, deps) = manifest(&root.join(dir));
        assert_eq!(&got, name);
        assert_eq!(deps, allowed.to_vec(), "{name} may use only {allowed:?}");
        // and never one above it
        assert!(deps.iter().all(|d| LAYERS[..i].iter().any(|l| l.1 == d)), "{name}: {deps:?}");
    }
    // the root package (the command line and the facade) is the top
    let (name, deps) = manifest(root);
    let mut all = LAYERS.map(|l| l.1.to_string()).to_vec();
    all.sort();
    assert_eq!((name.as_str(), deps), ("aptrial", all));
}
