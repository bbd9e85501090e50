//! Command-line flags against `--set` overrides of the same configuration field.

use anyhow::{Result, bail};

/// Fails when a flag and a `--set` both give one field (`flags`: the flag's name, whether
/// it was given, and the field it sets): which of the two should win is not obvious, and
/// until 2026-12-25 `--set` silently won over all of them but `--demand-scale`, which won
/// over `--set`.
pub(crate) fn flags_against_overrides(
    flags: &[(&str, bool, &str)],
    overrides: &[String],
) -> Result<()> {
    for o in overrides {
        let (key, value) = o.split_once('=').unwrap_or((o, ""));
        let (key, value) = (key.trim(), value.trim());
        // A section's inline table (`--set 'fleet={size=10}'`) sets its fields too.
        let sets = |field: &str| {
            field == key || field.strip_prefix(key).is_some_and(|r| r.starts_with('.'))
        };
        if let Some((flag, _, field)) = flags.iter().find(|(_, given, f)| *given && sets(f)) {
            bail!("{flag} and --set {key}={value} both set `{field}`: give one of them");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_of_the_flags_field_or_its_section_conflicts_and_no_other() {
        let flags = [
            ("--vehicles", true, "fleet.size"),
            ("--seed", false, "seed"),
        ];
        let clash = |o: &str| flags_against_overrides(&flags, &[o.to_string()]).is_err();
        assert!(clash("fleet.size=10"));
        assert!(clash(" fleet.size = 10"));
        assert!(clash("fleet={size=10}"));
        // Another field of the section, a longer name, a flag not given.
        assert!(!clash("fleet.initial=\"uniform_nodes\""));
        assert!(!clash("fleets=1"));
        assert!(!clash("fleet.size_max=1"));
        assert!(!clash("seed=3"));
        let err = flags_against_overrides(&flags, &["fleet.size=10".into()]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "--vehicles and --set fleet.size=10 both set `fleet.size`: give one of them"
        );
    }
}
