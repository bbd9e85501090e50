//! The fields two configurations disagree on, for the messages that refuse a snapshot or a
//! training state taken with another configuration (each caller words them its own way).

use std::collections::BTreeMap;

/// One field whose value differs: its dotted key (`fleet.size`) and its value in each
/// configuration (`None`: not set there), as TOML literals.
pub type FieldChange = (String, Option<String>, Option<String>);

/// The fields of two configurations (TOML text, as `SimConfig::to_toml_string` writes it)
/// whose values differ, by dotted key in sorted order. Text that does not parse counts as
/// an empty configuration.
pub fn field_changes(a: &str, b: &str) -> Vec<FieldChange> {
    let (a, b) = (flat(a), flat(b));
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| (k.clone(), a.get(k).cloned(), b.get(k).cloned()))
        .collect()
}

fn flat(text: &str) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    if let Ok(t) = text.parse::<toml::Table>() {
        flatten("", &toml::Value::Table(t), &mut out);
    }
    out
}

fn flatten(prefix: &str, v: &toml::Value, out: &mut BTreeMap<String, String>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, v, out);
            }
        }
        other => {
            out.insert(prefix.to_string(), other.to_string());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_keys_are_dotted_and_unset_fields_are_none() {
        let a = "seed = 1\n[fleet]\nsize = 800\n";
        let b = "seed = 1\n[fleet]\nsize = 900\n[dqn]\ngamma = 0.9\n";
        assert_eq!(
            field_changes(a, b),
            vec![
                ("dqn.gamma".to_string(), None, Some("0.9".to_string())),
                (
                    "fleet.size".to_string(),
                    Some("800".to_string()),
                    Some("900".to_string())
                ),
            ]
        );
        assert!(field_changes(a, a).is_empty());
    }
}
