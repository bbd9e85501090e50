//! The parts of a [`PrepareSpec`] given as text — cell sides, date windows, cleaning-rule
//! files, the default name — parsed once for the CLI (`movi prepare`, `movi train`) and
//! the Python module (`movi.prepare`). `field` is what the caller calls the value (a
//! flag, `--cells`, or an argument, `cells`), so the error names what the user typed.

use super::{CellSpec, DateWindow, PAPER_CELL_DEG};
use crate::error::{EngineError, Result};
use crate::ingest::clean::CleaningRules;
use chrono::NaiveDate;
use std::path::Path;

/// Smallest cell side accepted, metres.
pub const MIN_CELL_M: f32 = 10.0;

impl CellSpec {
    /// `paper` (the authors' 0.3 / 218 ° squares) or a side in metres (at least 10).
    pub fn parse(field: &str, text: &str) -> Result<CellSpec> {
        if text == "paper" {
            return Ok(CellSpec::Degrees(PAPER_CELL_DEG));
        }
        match text.parse::<f32>() {
            Ok(v) if v.is_finite() && v >= MIN_CELL_M => Ok(CellSpec::Metres(v)),
            _ => Err(EngineError::ConfigValue {
                field: field.into(),
                value: text.into(),
                expected: format!("`paper` or a cell side in metres (at least {MIN_CELL_M})"),
            }),
        }
    }
}

fn parse_date(field: &str, text: &str) -> Result<NaiveDate> {
    NaiveDate::parse_from_str(text, "%Y-%m-%d").map_err(|_| EngineError::ConfigValue {
        field: field.into(),
        value: text.into(),
        expected: "a date like 2016-06-06".into(),
    })
}

impl DateWindow {
    /// The inclusive window `from..=to` (dates `YYYY-MM-DD`).
    pub fn parse(field: &str, from: &str, to: &str) -> Result<DateWindow> {
        let w = DateWindow {
            from: parse_date(field, from)?,
            to: parse_date(field, to)?,
        };
        if w.to < w.from {
            return Err(EngineError::ConfigValue {
                field: field.into(),
                value: format!("{from} .. {to}"),
                expected: format!("a last day on or after the first; {to} precedes {from}"),
            });
        }
        Ok(w)
    }
}

impl CleaningRules {
    /// Rules from a TOML document (unknown keys are errors); `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<CleaningRules> {
        toml::from_str(text).map_err(|e| EngineError::ConfigParse {
            origin: format!("cleaning rules {origin}"),
            message: e.to_string(),
        })
    }

    /// Rules from a TOML file.
    pub fn from_file(path: &Path) -> Result<CleaningRules> {
        let text = std::fs::read_to_string(path).map_err(|source| EngineError::ConfigRead {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }
}

/// A scenario's name when none is given: its directory's.
pub fn default_name(out: &Path) -> String {
    out.file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| "scenario".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_windows_and_rules_name_the_field() {
        assert_eq!(
            CellSpec::parse("cells", "paper").unwrap(),
            CellSpec::Degrees(PAPER_CELL_DEG)
        );
        assert_eq!(
            CellSpec::parse("cells", "150").unwrap(),
            CellSpec::Metres(150.0)
        );
        let e = CellSpec::parse("--cells", "5").unwrap_err().to_string();
        assert!(e.contains("--cells") && e.contains("at least 10"), "{e}");
        let w = DateWindow::parse("from/to", "2016-06-06", "2016-06-12").unwrap();
        assert_eq!(w.to - w.from, chrono::Duration::days(6));
        let e = DateWindow::parse("from/to", "2016-06-12", "2016-06-06").unwrap_err();
        assert!(e.to_string().contains("precedes"), "{e}");
        let e = DateWindow::parse("train_from", "June", "2016-06-06").unwrap_err();
        assert!(e.to_string().contains("train_from"), "{e}");
        let e = CleaningRules::from_toml_str("nope = 1", "r.toml").unwrap_err();
        assert!(e.to_string().contains("r.toml"), "{e}");
        assert_eq!(default_name(Path::new("scenarios/june")), "june");
    }
}
