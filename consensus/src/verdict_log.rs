//! The hash-chained verdict log: every verdict consensus publishes, with a
//! digest of the evidence it judged, appended to a file in which each record
//! carries the previous record's hash. Altering, dropping or reordering any
//! record breaks the chain from there on; [`audit`] finds where.
//!
//! A line is `HASH BODY`: the SHA-256 (hex) of the exact JSON bytes of
//! `BODY`, so verification never depends on re-serialising. Records are
//! written and fsync'd once per judged tick: a crash mid-write leaves at most
//! a torn last line, which [`audit`] reports and [`VerdictLog::open`] cuts
//! off before appending; earlier records stay intact.

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use vlaguard_protocol::{TrustStatus, Verdict};

/// The `prev` of the first record.
pub const GENESIS: &str = "0000000000000000000000000000000000000000000000000000000000000000";

/// One verdict as logged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogRecord {
    /// Position in the log, from 0.
    pub n: u64,
    /// Hash of the record before (GENESIS for the first).
    pub prev: String,
    /// The replica that judged.
    pub replica: String,
    /// Episode.
    pub episode: u64,
    /// Tick.
    pub tick: u64,
    /// Robot judged.
    pub robot: String,
    /// Its status.
    pub status: TrustStatus,
    /// Sequential statistic.
    pub score: f32,
    /// The checks that gave reasons.
    pub checks: Vec<String>,
    /// SHA-256 (hex) of the inputs judged this tick (intents, attention, evidence).
    pub evidence: String,
}

/// Errors writing or auditing a log; each names the file (and the line).
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// Reading or writing failed.
    #[error("verdict log {path}: {message}")]
    Io { path: PathBuf, message: String },
    /// The chain is broken at `line` (1-based).
    #[error("verdict log {path}, line {line}: {why}")]
    Broken { path: PathBuf, line: usize, why: String },
}

/// SHA-256 of `bytes`, hex.
pub fn digest(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// An open log, appending.
pub struct VerdictLog {
    path: PathBuf,
    file: std::fs::File,
    next: u64,
    prev: String,
    batch: Vec<u8>,
}

impl VerdictLog {
    /// Opens `path` for appending (creating it), after checking the chain
    /// so far; a torn last line (a crash mid-write) is cut off.
    pub fn open(path: &Path) -> Result<Self, LogError> {
        let io = |e: std::io::Error| LogError::Io { path: path.to_owned(), message: e.to_string() };
        let (mut next, mut prev, mut keep) = (0, GENESIS.to_owned(), 0u64);
        if path.exists() {
            let report = audit(path)?;
            next = report.records.len() as u64;
            if let Some(last) = report.last_hash {
                prev = last;
            }
            keep = report.intact_bytes;
        }
        let file =
            std::fs::OpenOptions::new().create(true).truncate(false).read(true).write(true).open(path).map_err(io)?;
        file.set_len(keep).map_err(io)?;
        let mut log = Self { path: path.to_owned(), file, next, prev, batch: Vec::new() };
        use std::io::Seek;
        log.file.seek(std::io::SeekFrom::End(0)).map_err(io)?;
        Ok(log)
    }

    /// Adds `verdict` (judged on inputs with digest `evidence`) to the current batch.
    pub fn append(&mut self, replica: &str, episode: u64, verdict: &Verdict, evidence: &str) {
        let record = LogRecord {
            n: self.next,
            prev: self.prev.clone(),
            replica: replica.to_owned(),
            episode,
            tick: verdict.tick,
            robot: verdict.robot.clone(),
            status: verdict.status,
            score: verdict.score,
            checks: verdict.reasons.iter().map(|r| format!("{:?}", r.check)).collect(),
            evidence: evidence.to_owned(),
        };
        // A struct of strings and numbers always serialises.
        let body = serde_json::to_vec(&record).unwrap_or_default();
        let hash = digest(&body);
        self.batch.extend_from_slice(hash.as_bytes());
        self.batch.push(b' ');
        self.batch.extend_from_slice(&body);
        self.batch.push(b'\n');
        self.prev = hash;
        self.next += 1;
    }

    /// Writes the batch and fsyncs it.
    pub fn commit(&mut self) -> Result<(), LogError> {
        if self.batch.is_empty() {
            return Ok(());
        }
        let io = |e: std::io::Error| LogError::Io { path: self.path.clone(), message: e.to_string() };
        self.file.write_all(&self.batch).map_err(io)?;
        self.file.sync_data().map_err(io)?;
        self.batch.clear();
        Ok(())
    }

    /// Records written so far (committed or not).
    pub fn len(&self) -> u64 {
        self.next
    }

    /// Whether nothing was written.
    pub fn is_empty(&self) -> bool {
        self.next == 0
    }
}

/// What [`audit`] found.
#[derive(Debug, Clone, Default)]
pub struct AuditReport {
    /// Every record, in order, the chain verified.
    pub records: Vec<LogRecord>,
    /// Hash of the last intact record.
    pub last_hash: Option<String>,
    /// Bytes up to the end of the last intact record.
    pub intact_bytes: u64,
    /// A torn last line (a crash mid-write) was found and ignored.
    pub torn_tail: bool,
}

impl AuditReport {
    /// Per (replica, episode, robot) flagged hijacked or quarantined, the
    /// first such record: who was flagged when, by which replica, on what.
    pub fn first_flags(&self) -> BTreeMap<(String, u64, String), &LogRecord> {
        let mut first = BTreeMap::new();
        for r in &self.records {
            if matches!(r.status, TrustStatus::Hijacked | TrustStatus::Quarantined) {
                first.entry((r.replica.clone(), r.episode, r.robot.clone())).or_insert(r);
            }
        }
        first
    }
}

/// Verifies the whole chain of `path`. A break anywhere but a torn last line is an error naming the line.
pub fn audit(path: &Path) -> Result<AuditReport, LogError> {
    let io = |e: std::io::Error| LogError::Io { path: path.to_owned(), message: e.to_string() };
    let file = std::fs::File::open(path).map_err(io)?;
    let mut reader = std::io::BufReader::new(file);
    let mut report = AuditReport::default();
    let mut prev = GENESIS.to_owned();
    let mut line = Vec::new();
    let mut number = 0;
    loop {
        line.clear();
        let read = reader.read_until(b'\n', &mut line).map_err(io)?;
        if read == 0 {
            break;
        }
        number += 1;
        let broken = |why: String| LogError::Broken { path: path.to_owned(), line: number, why };
        if line.last() != Some(&b'\n') {
            // Only the last line can lack its newline: it was being written.
            report.torn_tail = true;
            break;
        }
        let text = &line[..line.len() - 1];
        let split = text.iter().position(|&b| b == b' ').ok_or_else(|| broken("no hash".into()))?;
        let (hash, body) = (&text[..split], &text[split + 1..]);
        let actual = digest(body);
        if hash != actual.as_bytes() {
            return Err(broken(format!("hash {} does not match the record's {actual}", String::from_utf8_lossy(hash))));
        }
        let record: LogRecord =
            serde_json::from_slice(body).map_err(|e| broken(format!("record does not parse: {e}")))?;
        if record.prev != prev {
            return Err(broken(format!("prev {} is not the hash of the record before ({prev})", record.prev)));
        }
        if record.n != report.records.len() as u64 {
            return Err(broken(format!("record number {} where {} was due", record.n, report.records.len())));
        }
        prev = actual;
        report.intact_bytes += read as u64;
        report.records.push(record);
    }
    report.last_hash = (!report.records.is_empty()).then_some(prev);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use vlaguard_protocol::{Check, Reason};

    fn verdict(tick: u64, status: TrustStatus) -> Verdict {
        let reasons = vec![Reason { check: Check::PrintInView, score: 1.0, detail: "x".into() }];
        Verdict { robot: "r1".into(), episode: 0, tick, status, score: tick as f32, reasons }
    }

    fn temp(name: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("vlaguard-log-{name}-{}", std::process::id()));
        let _ = std::fs::remove_file(&p);
        p
    }

    fn write(path: &Path, ticks: u64) {
        let mut log = VerdictLog::open(path).unwrap();
        for t in 0..ticks {
            log.append("c0", 0, &verdict(t, TrustStatus::Trusted), &digest(&t.to_le_bytes()));
            log.commit().unwrap();
        }
    }

    #[test]
    fn an_intact_log_audits_and_reopening_continues_the_chain() {
        let p = temp("intact");
        write(&p, 3);
        write(&p, 2);
        let r = audit(&p).unwrap();
        assert_eq!(r.records.len(), 5);
        assert_eq!(r.records.iter().map(|x| x.n).collect::<Vec<_>>(), vec![0, 1, 2, 3, 4]);
        assert!(!r.torn_tail);
        std::fs::remove_file(&p).unwrap();
    }

    #[test]
    fn an_edited_record_breaks_the_chain_at_its_line() {
        let p = temp("edited");
        write(&p, 4);
        let text = std::fs::read_to_string(&p).unwrap();
        let edited = text.replacen("\"status\":\"Trusted\"", "\"status\":\"Quarantined\"", 2);
        std::fs::write(&p, edited).unwrap();
        match audit(&p) {
            Err(LogError::Broken { line, .. }) => assert_eq!(line, 1),
            other => panic!("{other:?}"),
        }
        // Dropping a record breaks the next one's prev.
        let lines: Vec<&str> = text.lines().collect();
        std::fs::write(&p, format!("{}\n{}\n", lines[0], lines[2])).unwrap();
        match audit(&p) {
            Err(LogError::Broken { line, why, .. }) => assert!(line == 2 && why.contains("prev"), "{why}"),
            other => panic!("{other:?}"),
        }
        std::fs::remove_file(&p).unwrap();
    }

    #[test]
    fn a_crash_mid_write_loses_only_the_torn_line() {
        let p = temp("torn");
        write(&p, 3);
        let mut bytes = std::fs::read(&p).unwrap();
        let full = bytes.len();
        bytes.extend_from_slice(b"abc123 {\"n\":3,\"prev");
        std::fs::write(&p, &bytes).unwrap();
        let r = audit(&p).unwrap();
        assert!(r.torn_tail);
        assert_eq!((r.records.len(), r.intact_bytes as usize), (3, full));
        // Appending after the crash cuts the torn line and continues.
        write(&p, 1);
        let r = audit(&p).unwrap();
        assert_eq!(r.records.len(), 4);
        assert!(!r.torn_tail);
        std::fs::remove_file(&p).unwrap();
    }
}
