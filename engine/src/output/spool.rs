//! Spooled tables: the streaming form of a result table that a snapshot can resume.
//!
//! A Parquet file is only readable once its footer is written, and a writer in the middle
//! of a file cannot be saved and rebuilt. So a run that may be resumed streams each table
//! into Arrow IPC *stream* segments under `.movi-snapshot/spool/FILE/` (`000000.arrows`,
//! ...): appendable, readable without a footer. A snapshot closes the open segment (its
//! end-of-stream marker written, fsynced) and records how many segments are closed
//! ([`SpoolMark`]); a resumed run deletes the segments after the mark (rows written after
//! the snapshot by the killed process) and goes on with the next. At the end the
//! segments are read back in order, cut into the same 65 536-row batches the direct
//! writer hands Parquet, and written as the final file, so a spooled table's Parquet
//! bytes are those of a run that wrote it directly, however often it was interrupted,
//! with memory bounded by two batches.

use crate::error::{EngineError, Result};
use arrow_array::RecordBatch;
use arrow_ipc::reader::StreamReader;
use arrow_ipc::writer::StreamWriter;
use arrow_schema::SchemaRef;
use parquet::arrow::ArrowWriter;
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};

/// How far a spooled table got when a snapshot was taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SpoolMark {
    /// Closed segments (all rows up to the snapshot).
    pub segments: u32,
    /// Rows in them.
    pub rows: u64,
}

/// The IPC segments of one table.
pub(crate) struct Spool {
    dir: PathBuf,
    schema: SchemaRef,
    segments: u32,
    open: Option<StreamWriter<BufWriter<File>>>,
}

fn err(path: &Path, m: impl std::fmt::Display) -> EngineError {
    EngineError::Output {
        path: path.to_path_buf(),
        message: m.to_string(),
    }
}

impl Spool {
    /// An empty spool in `dir` (anything there before is removed).
    pub(crate) fn create(dir: &Path, schema: SchemaRef) -> Result<Self> {
        if dir.exists() {
            std::fs::remove_dir_all(dir).map_err(|e| err(dir, e))?;
        }
        std::fs::create_dir_all(dir).map_err(|e| err(dir, e))?;
        Ok(Spool {
            dir: dir.to_path_buf(),
            schema,
            segments: 0,
            open: None,
        })
    }

    /// The spool in `dir` as it was at `mark`: later segments (written after the snapshot
    /// by a process that was then killed) are deleted; a missing closed one is an error.
    pub(crate) fn resume(dir: &Path, schema: SchemaRef, mark: SpoolMark) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| err(dir, e))?;
        for e in std::fs::read_dir(dir).map_err(|e| err(dir, e))? {
            let e = e.map_err(|e| err(dir, e))?;
            let name = e.file_name().to_string_lossy().to_string();
            let index = name
                .strip_suffix(".arrows")
                .and_then(|n| n.parse::<u32>().ok());
            if index.is_none_or(|i| i >= mark.segments) {
                std::fs::remove_file(e.path()).map_err(|x| err(&e.path(), x))?;
            }
        }
        let spool = Spool {
            dir: dir.to_path_buf(),
            schema,
            segments: mark.segments,
            open: None,
        };
        for i in 0..mark.segments {
            let p = spool.segment(i);
            if !p.is_file() {
                return Err(err(
                    &p,
                    "spooled rows the snapshot counts on are missing: the run directory was \
                     changed since the snapshot",
                ));
            }
        }
        Ok(spool)
    }

    fn segment(&self, i: u32) -> PathBuf {
        self.dir.join(format!("{i:06}.arrows"))
    }

    /// Appends a batch to the open segment (opening the next one if none is).
    pub(crate) fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        if self.open.is_none() {
            let p = self.segment(self.segments);
            let f = File::create(&p).map_err(|e| err(&p, e))?;
            let w =
                StreamWriter::try_new(BufWriter::new(f), &self.schema).map_err(|e| err(&p, e))?;
            self.open = Some(w);
        }
        let p = self.segment(self.segments);
        self.open
            .as_mut()
            .expect("opened above")
            .write(batch)
            .map_err(|e| err(&p, e))
    }

    /// Ends the open segment durably (end-of-stream marker, fsync); returns the number
    /// of closed segments.
    pub(crate) fn close_segment(&mut self) -> Result<u32> {
        if let Some(mut w) = self.open.take() {
            let p = self.segment(self.segments);
            w.finish().map_err(|e| err(&p, e))?;
            let f = w
                .into_inner()
                .map_err(|e| err(&p, e))?
                .into_inner()
                .map_err(|e| err(&p, e.error()))?;
            f.sync_all().map_err(|e| err(&p, e))?;
            self.segments += 1;
            crate::snapshot::sync_dir(&self.dir)?;
        }
        Ok(self.segments)
    }

    /// Closes the spool and writes its rows through `writer` in batches of `rows_per`
    /// rows (the last one shorter). The segments stay: a process killed before the
    /// run's manifest is written resumes from its snapshot, which counts on them (the
    /// run removes `.movi-snapshot/` once it is complete).
    pub(crate) fn drain_into(
        mut self,
        writer: &mut ArrowWriter<File>,
        rows_per: usize,
        target: &Path,
    ) -> Result<()> {
        self.close_segment()?;
        let mut pending: Vec<RecordBatch> = Vec::new();
        let mut held = 0usize;
        let concat = |parts: &[RecordBatch]| {
            arrow_select::concat::concat_batches(&self.schema, parts).map_err(|e| err(target, e))
        };
        for i in 0..self.segments {
            let p = self.segment(i);
            let f = File::open(&p).map_err(|e| err(&p, e))?;
            let reader = StreamReader::try_new(BufReader::new(f), None).map_err(|e| err(&p, e))?;
            for batch in reader {
                let batch = batch.map_err(|e| err(&p, e))?;
                held += batch.num_rows();
                pending.push(batch);
                while held >= rows_per {
                    let all = concat(&pending)?;
                    // Copies of exactly the batch the direct writer would have built.
                    writer
                        .write(&concat(&[all.slice(0, rows_per)])?)
                        .map_err(|e| err(target, e))?;
                    held -= rows_per;
                    // A fresh copy, so the next head batch starts at offset 0 too.
                    pending = vec![concat(&[all.slice(rows_per, held)])?];
                }
            }
        }
        if held > 0 {
            writer
                .write(&concat(&pending)?)
                .map_err(|e| err(target, e))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use crate::output::{TableWriter, TimeseriesRow};
    use std::path::PathBuf;

    fn row(i: u64) -> TimeseriesRow {
        TimeseriesRow {
            bin_start_s: i as i64 * 60,
            time_ms: i as i64 * 60_000,
            in_window: !i.is_multiple_of(3),
            requests: i % 17,
            accepted: i % 13,
            rejected: i % 4,
            mean_wait_s: (!i.is_multiple_of(5)).then_some(i as f64 * 0.25),
            idle_cruising_s: (i % 101) as f64,
            dispatches: i % 7,
            idle: (i % 50) as u32,
            dispatched: 1,
            en_route: 2,
            occupied: (i % 9) as u32,
        }
    }

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("movi-spool-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_spooled_table_killed_and_resumed_writes_the_direct_writers_bytes() {
        // Over two row groups' worth of rows, so re-cutting the batches matters.
        let n = 150_000u64;
        let direct = dir("direct");
        let mut w = TableWriter::<TimeseriesRow>::create(&direct).unwrap();
        (0..n).for_each(|i| w.push(row(i)).unwrap());
        w.finish().unwrap();

        let spooled = dir("spooled");
        let mut w = TableWriter::<TimeseriesRow>::create_spooled(&spooled).unwrap();
        (0..10).for_each(|i| w.push(row(i)).unwrap());
        w.checkpoint().unwrap();
        (10..70_001).for_each(|i| w.push(row(i)).unwrap());
        let mark = w.checkpoint().unwrap();
        assert_eq!(mark.rows, 70_001);
        // Rows after the mark reach the spool, then the process "dies".
        (70_001..140_000).for_each(|i| w.push(row(i)).unwrap());
        drop(w);
        let mut w = TableWriter::<TimeseriesRow>::resume_spooled(&spooled, mark).unwrap();
        (70_001..n).for_each(|i| w.push(row(i)).unwrap());
        assert_eq!(w.finish().unwrap(), n);
        let file = "timeseries.parquet";
        assert!(
            std::fs::read(direct.join(file)).unwrap() == std::fs::read(spooled.join(file)).unwrap(),
            "spooled and direct bytes differ"
        );
        // The segments stay until the run is complete (a kill before its manifest resumes
        // from them); a second finish from the same mark gives the same bytes again.
        let mut w = TableWriter::<TimeseriesRow>::resume_spooled(&spooled, mark).unwrap();
        (70_001..n).for_each(|i| w.push(row(i)).unwrap());
        w.finish().unwrap();
        assert!(
            std::fs::read(direct.join(file)).unwrap() == std::fs::read(spooled.join(file)).unwrap(),
            "a second finish from the mark differs"
        );
        let _ = std::fs::remove_dir_all(&direct);
        let _ = std::fs::remove_dir_all(&spooled);
    }
}
