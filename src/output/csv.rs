//! # Streamed CSV tables
//!
//! One header line of named columns, units in the names (`t_s,P_LV_mmHg,Q_ml_per_s`), then one
//! line per [`CsvWriter::row`]. Rows go straight to a buffered file: a run never holds its whole
//! table in memory. Numbers are written with Rust's shortest round-trip form (`{:?}`), which
//! switches to exponent notation for very large or small magnitudes (`1e-7`), so every value
//! reads back bit-exactly with any CSV reader.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// A CSV table being written row by row.
pub struct CsvWriter {
    out: BufWriter<File>,
    path: PathBuf,
    columns: Vec<String>,
    rows: u64,
    /// Bytes written so far, header included (the file's length once flushed).
    bytes: u64,
    line: String,
}

impl CsvWriter {
    /// Create (truncate) `path` and write the header. Column names must be non-empty and must
    /// not contain commas, quotes or line breaks (units belong in the name: `P_LV_mmHg`).
    pub fn create(path: impl AsRef<Path>, columns: &[&str]) -> Result<CsvWriter> {
        let path = path.as_ref().to_path_buf();
        Self::check_columns(&path, columns)?;
        let file = File::create(&path).map_err(|e| Error::io(&path, e))?;
        let mut out = BufWriter::new(file);
        let header = columns.join(",");
        writeln!(out, "{header}").map_err(|e| Error::io(&path, e))?;
        Ok(CsvWriter {
            out,
            path,
            columns: columns.iter().map(|s| s.to_string()).collect(),
            rows: 0,
            bytes: header.len() as u64 + 1,
            line: String::new(),
        })
    }

    /// Continue a table written by [`create`](Self::create): keep its first `keep_bytes` bytes
    /// (what [`bytes`](Self::bytes) said when a checkpoint was taken; anything after is from
    /// the interrupted run and is dropped), check that its header is `columns`, and append.
    pub fn resume(path: impl AsRef<Path>, columns: &[&str], keep_bytes: u64) -> Result<CsvWriter> {
        let path = path.as_ref().to_path_buf();
        Self::check_columns(&path, columns)?;
        let file = std::fs::OpenOptions::new().read(true).write(true).open(&path).map_err(|e| Error::io(&path, e))?;
        let len = file.metadata().map_err(|e| Error::io(&path, e))?.len();
        if len < keep_bytes {
            return Err(Error::Output(format!("CSV {}: {len} bytes, but the checkpoint was taken at {keep_bytes}; the table was cut short after the checkpoint and cannot be continued", path.display())));
        }
        file.set_len(keep_bytes).map_err(|e| Error::io(&path, e))?;
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let header = columns.join(",");
        let first = text.lines().next().unwrap_or("");
        if first != header || !text.ends_with('\n') {
            return Err(Error::Output(format!("CSV {}: its header `{first}` is not this run's `{header}` (or its last row is incomplete); it cannot be continued", path.display())));
        }
        let rows = text.lines().count() as u64 - 1;
        let mut file = file;
        use std::io::Seek as _;
        file.seek(std::io::SeekFrom::End(0)).map_err(|e| Error::io(&path, e))?;
        Ok(CsvWriter { out: BufWriter::new(file), path, columns: columns.iter().map(|s| s.to_string()).collect(), rows, bytes: keep_bytes, line: String::new() })
    }

    /// Cut the table back to its first `keep_bytes` bytes (a length [`bytes`](Self::bytes)
    /// gave earlier) and go on appending there: a run that rolls back drops the rows written
    /// after the state it returns to, so none appears twice.
    pub fn rewind(&mut self, keep_bytes: u64) -> Result<()> {
        self.flush()?;
        let cols: Vec<String> = self.columns.clone();
        let refs: Vec<&str> = cols.iter().map(String::as_str).collect();
        *self = CsvWriter::resume(&self.path, &refs, keep_bytes)?;
        Ok(())
    }

    fn check_columns(path: &Path, columns: &[&str]) -> Result<()> {
        let path = path.to_path_buf();
        if columns.is_empty() {
            return Err(Error::Output(format!("CSV {}: no columns given", path.display())));
        }
        for (i, c) in columns.iter().enumerate() {
            if c.is_empty() || c.contains([',', '"', '\n', '\r']) {
                return Err(Error::Output(format!(
                    "CSV {}: column {i} name {c:?} is invalid (must be non-empty, without commas, quotes or line breaks)",
                    path.display()
                )));
            }
            if columns[..i].contains(c) {
                return Err(Error::Output(format!("CSV {}: column name {c:?} appears twice", path.display())));
            }
        }
        Ok(())
    }

    /// Append one row; `values.len()` must equal the number of columns and every value must be
    /// finite (a NaN in a table is a bug upstream, reported here with its row and column).
    pub fn row(&mut self, values: &[f64]) -> Result<()> {
        if values.len() != self.columns.len() {
            return Err(Error::Output(format!(
                "CSV {}: row {} has {} values, the header has {} columns ({})",
                self.path.display(),
                self.rows,
                values.len(),
                self.columns.len(),
                self.columns.join(",")
            )));
        }
        if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(Error::Output(format!(
                "CSV {}: row {} column `{}` is {v}",
                self.path.display(),
                self.rows,
                self.columns[i]
            )));
        }
        use std::fmt::Write as _;
        self.line.clear();
        for (i, v) in values.iter().enumerate() {
            if i > 0 {
                self.line.push(',');
            }
            // `{:?}` is the shortest representation that round-trips; `-0.0` prints as `-0.0`.
            let _ = write!(self.line, "{v:?}");
        }
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes()).map_err(|e| Error::io(&self.path, e))?;
        self.rows += 1;
        self.bytes += self.line.len() as u64;
        Ok(())
    }

    /// Push buffered rows to the file (call at output times so a crashed run keeps its table).
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().map_err(|e| Error::io(&self.path, e))
    }

    /// Rows written so far (header not counted).
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Bytes written so far, header included: the file's length after [`flush`](Self::flush).
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for CsvWriter {
    fn drop(&mut self) {
        // Best effort; callers that care about the error call `flush` themselves.
        let _ = self.out.flush();
    }
}

impl std::fmt::Display for CsvWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "CSV {}: {} columns, {} rows", self.path.display(), self.columns.len(), self.rows)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_bit_exact_and_rejects_bad_rows() {
        let dir = lpn::scratch::ScratchDir::new("csv");
        let path = dir.join("t.csv");
        let vals = [[0.0, 1e-7, -3.25], [0.1 + 0.2, 1e300, f64::MIN_POSITIVE]];
        {
            let mut w = CsvWriter::create(&path, &["t_s", "P_LV_mmHg", "Q_ml_per_s"]).unwrap();
            for r in &vals {
                w.row(r).unwrap();
            }
            assert!(w.row(&[1.0, 2.0]).is_err(), "short row must be rejected");
            assert!(w.row(&[1.0, f64::NAN, 2.0]).is_err(), "NaN must be rejected");
            assert_eq!(w.rows(), 2);
            w.flush().unwrap();
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some("t_s,P_LV_mmHg,Q_ml_per_s"));
        for r in &vals {
            let got: Vec<f64> = lines.next().unwrap().split(',').map(|s| s.parse().unwrap()).collect();
            // Exact equality: `{:?}` is documented to round-trip.
            assert_eq!(got.as_slice(), r.as_slice());
        }
        assert_eq!(lines.next(), None);
        assert!(CsvWriter::create(dir.join("u.csv"), &["a,b"]).is_err());
        assert!(CsvWriter::create(dir.join("u.csv"), &["a", "a"]).is_err());
    }

    #[test]
    fn a_resumed_table_drops_the_rows_after_the_checkpoint_and_continues() {
        let dir = lpn::scratch::ScratchDir::new("csv-resume");
        let path = dir.join("t.csv");
        let cols = ["t_s", "q_ml_s"];
        let keep = {
            let mut w = CsvWriter::create(&path, &cols).unwrap();
            w.row(&[0.1, 1.5]).unwrap();
            w.row(&[0.2, -2.5]).unwrap();
            w.flush().unwrap();
            let keep = w.bytes();
            assert_eq!(keep, std::fs::metadata(&path).unwrap().len(), "bytes() is the flushed length");
            w.row(&[0.3, 9.0]).unwrap(); // written after the checkpoint: must go
            keep
        };
        {
            let mut w = CsvWriter::resume(&path, &cols, keep).unwrap();
            assert_eq!(w.rows(), 2);
            w.row(&[0.3, 3.5]).unwrap();
            assert_eq!(w.bytes(), keep + "0.3,3.5\n".len() as u64);
        }
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "t_s,q_ml_s\n0.1,1.5\n0.2,-2.5\n0.3,3.5\n");
        // Another header, or a table shorter than the checkpoint says, is refused by name.
        let e = CsvWriter::resume(&path, &["t_s", "p_mmHg"], keep).err().unwrap().to_string();
        assert!(e.contains("is not this run's `t_s,p_mmHg`"), "{e}");
        let e = CsvWriter::resume(&path, &cols, 10_000).err().unwrap().to_string();
        assert!(e.contains("cut short"), "{e}");
    }
}
