//! The per-agent per-step CSV log: its format, a writer and a reader.
//!
//! `simulate`, `demo` and `run` write it with [`LogWriter`]; `plot` and the
//! HTML report read it with [`read_log`]. The file is a header line
//! ([`LOG_HEADER`]) then one row per agent per step, rows grouped by step in
//! ascending step order. Agents may join (first appear at some step) or leave
//! (stop appearing).
//!
//! Units and frames: positions `n, e, d` and the centre `cn, ce, cd` are in the
//! fleet frame (local NED, metres, `d` down-positive: altitude is `-d`);
//! velocities `vn, ve, vd` are the commanded velocity in m/s in the same frame;
//! `t` is seconds; `r` and the band radii are weighted distances in metres
//! (SPEC 1.1); `gamma` and `lambda` are dimensionless.
//!
//! Floats are written with a fixed number of decimals ([`LogRow::write_csv`]), so
//! the same rows always give a byte-identical file.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

/// The header line of the CSV log, without the line end. Column order is fixed.
pub const LOG_HEADER: &str =
    "step,t,id,n,e,d,vn,ve,vd,cn,ce,cd,r,r_spacing,r_star,r_in,r_out,gamma,lambda,dr_avoid";

/// The column names of [`LOG_HEADER`], in order.
pub const LOG_COLUMNS: [&str; 20] = [
    "step",
    "t",
    "id",
    "n",
    "e",
    "d",
    "vn",
    "ve",
    "vd",
    "cn",
    "ce",
    "cd",
    "r",
    "r_spacing",
    "r_star",
    "r_in",
    "r_out",
    "gamma",
    "lambda",
    "dr_avoid",
];

/// One row of the log: one agent at the start of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogRow {
    /// Step number (0-based, ascending through the file).
    pub step: u64,
    /// Time of the step, seconds since the start of the run.
    pub t: f64,
    /// Agent id (the vehicle's system id when flying).
    pub id: u32,
    /// Position at the start of the step, fleet frame NED metres `[n, e, d]`.
    pub pos: [f64; 3],
    /// Commanded velocity for the step, fleet frame NED m/s `[vn, ve, vd]`.
    pub vel: [f64; 3],
    /// Formation centre, fleet frame NED metres `[cn, ce, cd]`.
    pub centre: [f64; 3],
    /// Weighted distance from the centre, `sqrt(dn^2 + gamma^2 de^2 + lambda^2 dd^2)`, metres.
    pub r: f64,
    /// Dispersion radius in force, metres.
    pub r_spacing: f64,
    /// Target weighted distance (north semi-axis), metres.
    pub r_star: f64,
    /// Inner band edge `r_star - dr_in`, metres.
    pub r_in: f64,
    /// Outer band edge `r_star + dr_out`, metres.
    pub r_out: f64,
    /// North semi-axis / east semi-axis (dimensionless).
    pub gamma: f64,
    /// North semi-axis / down semi-axis (dimensionless).
    pub lambda: f64,
    /// Collision radius between two agents, metres.
    pub dr_avoid: f64,
}

impl LogRow {
    /// Speed of the commanded velocity, m/s.
    pub fn speed(&self) -> f64 {
        let [a, b, c] = self.vel;
        (a * a + b * b + c * c).sqrt()
    }

    /// Altitude (up-positive metres) of the agent: `-d`.
    pub fn alt(&self) -> f64 {
        -self.pos[2]
    }

    /// Writes the row as one CSV line (with `\n`).
    ///
    /// `t` gets 6 decimals, positions, velocities, the centre and every
    /// distance 6, `gamma` and `lambda` 9: fixed formats, so output is
    /// deterministic.
    pub fn write_csv<W: Write>(&self, w: &mut W) -> io::Result<()> {
        let [n, e, d] = self.pos;
        let [vn, ve, vd] = self.vel;
        let [cn, ce, cd] = self.centre;
        writeln!(
            w,
            "{},{:.6},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.9},{:.9},{:.6}",
            self.step,
            self.t,
            self.id,
            n,
            e,
            d,
            vn,
            ve,
            vd,
            cn,
            ce,
            cd,
            self.r,
            self.r_spacing,
            self.r_star,
            self.r_in,
            self.r_out,
            self.gamma,
            self.lambda,
            self.dr_avoid
        )
    }
}

/// A buffered writer of the CSV log: writes [`LOG_HEADER`] first, then rows.
#[derive(Debug)]
pub struct LogWriter<W: Write = BufWriter<File>> {
    out: W,
}

impl LogWriter<BufWriter<File>> {
    /// Creates (or truncates) the file at `path` and writes the header.
    pub fn create(path: &Path) -> io::Result<Self> {
        let file = File::create(path).map_err(|e| {
            io::Error::new(e.kind(), format!("cannot create {}: {e}", path.display()))
        })?;
        Self::new(BufWriter::new(file))
    }
}

impl<W: Write> LogWriter<W> {
    /// Wraps `out` (which should be buffered) and writes the header line.
    pub fn new(mut out: W) -> io::Result<Self> {
        out.write_all(LOG_HEADER.as_bytes())?;
        out.write_all(b"\n")?;
        Ok(Self { out })
    }

    /// Appends one row.
    pub fn write_row(&mut self, row: &LogRow) -> io::Result<()> {
        row.write_csv(&mut self.out)
    }

    /// Flushes buffered rows to the underlying writer.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the underlying writer.
    pub fn into_inner(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// Why a log could not be read. Every variant names the file; row errors name
/// the line (1-based, the header is line 1) and, where one is at fault, the column.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file could not be opened or read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The log file.
        path: PathBuf,
        /// The I/O error.
        source: io::Error,
    },
    /// The header line is missing or is not [`LOG_HEADER`].
    #[error("{}:1: bad header: {reason}", path.display())]
    Header {
        /// The log file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A data row is malformed.
    #[error("{}:{line}: {}{reason}", path.display(), column_prefix(column))]
    Row {
        /// The log file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The column at fault, if one is.
        column: Option<&'static str>,
        /// What is wrong.
        reason: String,
    },
}

fn column_prefix(column: &Option<&'static str>) -> String {
    match column {
        Some(c) => format!("column `{c}`: "),
        None => String::new(),
    }
}

/// One step of the log: its number, time, and the rows that belong to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepSpan {
    /// Step number.
    pub step: u64,
    /// Time of the step, seconds (that of its first row).
    pub t: f64,
    /// Index of the step's first row in [`FleetLog::rows`].
    pub first: usize,
    /// Number of rows (agents) in the step.
    pub len: usize,
}

/// A whole log in memory, indexed by step and by agent.
#[derive(Debug, Clone, Default)]
pub struct FleetLog {
    /// Every row, in file order (grouped by ascending step, each agent at most once a step).
    pub rows: Vec<LogRow>,
    /// The steps present, in ascending order.
    pub steps: Vec<StepSpan>,
    /// For each agent id, its row indices in step order.
    pub agents: BTreeMap<u32, Vec<usize>>,
    /// For each row, the index of its step in [`FleetLog::steps`].
    pub step_index: Vec<usize>,
}

impl FleetLog {
    /// Builds the indices from rows that are grouped by ascending step with
    /// each agent at most once a step (as [`read_log`] checks).
    pub fn from_rows(rows: Vec<LogRow>) -> Self {
        let mut steps: Vec<StepSpan> = Vec::new();
        let mut agents: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        let mut step_index = Vec::with_capacity(rows.len());
        for (i, row) in rows.iter().enumerate() {
            match steps.last_mut() {
                Some(s) if s.step == row.step => s.len += 1,
                _ => steps.push(StepSpan {
                    step: row.step,
                    t: row.t,
                    first: i,
                    len: 1,
                }),
            }
            step_index.push(steps.len() - 1);
            agents.entry(row.id).or_default().push(i);
        }
        Self {
            rows,
            steps,
            agents,
            step_index,
        }
    }

    /// The rows of step number `k` of [`FleetLog::steps`] (not the step value).
    pub fn step_rows(&self, k: usize) -> &[LogRow] {
        match self.steps.get(k) {
            Some(s) => &self.rows[s.first..s.first + s.len],
            None => &[],
        }
    }

    /// Splits an agent's rows into runs of consecutive logged steps: an agent
    /// absent from a step in which others were logged starts a new run, so a
    /// plot draws no line across the gap. Returns row indices.
    pub fn agent_runs(&self, id: u32) -> Vec<&[usize]> {
        let Some(idx) = self.agents.get(&id) else {
            return Vec::new();
        };
        let mut runs = Vec::new();
        let mut start = 0;
        for k in 1..idx.len() {
            if self.step_index[idx[k]] != self.step_index[idx[k - 1]] + 1 {
                runs.push(&idx[start..k]);
                start = k;
            }
        }
        if !idx.is_empty() {
            runs.push(&idx[start..]);
        }
        runs
    }

    /// The last row of the log (its final step's last agent), if any.
    pub fn last_row(&self) -> Option<&LogRow> {
        self.rows.last()
    }
}

/// Reads a CSV log written by [`LogWriter`].
///
/// Checks the header, the field count of every row, that every field parses
/// (integers for `step` and `id`, finite floats elsewhere), that steps never
/// go backwards and that no agent appears twice in a step. A trailing `\r`
/// (CRLF files) and a final empty line are accepted.
pub fn read_log(path: &Path) -> Result<FleetLog, LogError> {
    let io_err = |source| LogError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io_err)?;
    let mut reader = BufReader::with_capacity(1 << 16, file);
    let mut line = String::new();
    let read = reader.read_line(&mut line).map_err(|e| match e.kind() {
        io::ErrorKind::InvalidData => LogError::Header {
            path: path.to_path_buf(),
            reason: "not UTF-8 text".into(),
        },
        _ => io_err(e),
    })?;
    if read == 0 {
        return Err(LogError::Header {
            path: path.to_path_buf(),
            reason: "the file is empty (expected the header line)".into(),
        });
    }
    // A byte-order mark (spreadsheets write one) is not part of the first column name.
    let header = trim_eol(&line);
    let header = header.strip_prefix('\u{feff}').unwrap_or(header);
    check_header(header).map_err(|reason| LogError::Header {
        path: path.to_path_buf(),
        reason,
    })?;

    let mut rows: Vec<LogRow> = Vec::new();
    // Ids seen in the current step, to refuse duplicates.
    let mut ids_in_step: Vec<u32> = Vec::new();
    let mut lineno = 1;
    loop {
        line.clear();
        lineno += 1;
        match reader.read_line(&mut line) {
            Ok(0) => break,
            Ok(_) => {}
            Err(e) if e.kind() == io::ErrorKind::InvalidData => {
                return Err(LogError::Row {
                    path: path.to_path_buf(),
                    line: lineno,
                    column: None,
                    reason: "not UTF-8 text".into(),
                })
            }
            Err(e) => return Err(io_err(e)),
        }
        let text = trim_eol(&line);
        if text.is_empty() {
            // Only a last empty line is tolerated; check nothing follows.
            let mut rest = String::new();
            if reader.read_line(&mut rest).map_err(io_err)? == 0 {
                break;
            }
            return Err(LogError::Row {
                path: path.to_path_buf(),
                line: lineno,
                column: None,
                reason: "empty line".into(),
            });
        }
        let row = parse_row(text).map_err(|(column, reason)| LogError::Row {
            path: path.to_path_buf(),
            line: lineno,
            column,
            reason,
        })?;
        let row_err = |column, reason| LogError::Row {
            path: path.to_path_buf(),
            line: lineno,
            column: Some(column),
            reason,
        };
        if let Some(prev) = rows.last() {
            if row.step < prev.step {
                return Err(row_err(
                    "step",
                    format!(
                        "step {} after step {}: rows must be in ascending step order",
                        row.step, prev.step
                    ),
                ));
            }
            if row.step == prev.step {
                if ids_in_step.contains(&row.id) {
                    return Err(row_err(
                        "id",
                        format!("agent {} appears twice in step {}", row.id, row.step),
                    ));
                }
            } else {
                if row.t < prev.t {
                    return Err(row_err(
                        "t",
                        format!(
                            "time {} of step {} is before time {} of step {}",
                            row.t, row.step, prev.t, prev.step
                        ),
                    ));
                }
                ids_in_step.clear();
            }
        }
        ids_in_step.push(row.id);
        rows.push(row);
    }
    Ok(FleetLog::from_rows(rows))
}

fn trim_eol(line: &str) -> &str {
    let line = line.strip_suffix('\n').unwrap_or(line);
    line.strip_suffix('\r').unwrap_or(line)
}

fn check_header(header: &str) -> Result<(), String> {
    if header == LOG_HEADER {
        return Ok(());
    }
    let found: Vec<&str> = header.split(',').map(str::trim).collect();
    for (k, want) in LOG_COLUMNS.iter().enumerate() {
        match found.get(k) {
            None => {
                return Err(format!(
                    "missing column `{want}` (column {}; expected `{LOG_HEADER}`)",
                    k + 1
                ))
            }
            Some(got) if got != want => {
                return Err(format!(
                    "column {} is `{got}`, expected `{want}` (expected `{LOG_HEADER}`)",
                    k + 1
                ))
            }
            Some(_) => {}
        }
    }
    if found.len() > LOG_COLUMNS.len() {
        return Err(format!(
            "unexpected extra column `{}` (column {})",
            found[LOG_COLUMNS.len()],
            LOG_COLUMNS.len() + 1
        ));
    }
    Err(format!(
        "expected exactly `{LOG_HEADER}` (no spaces around commas)"
    ))
}

type FieldError = (Option<&'static str>, String);

fn parse_row(text: &str) -> Result<LogRow, FieldError> {
    let mut fields = [""; 20];
    let mut count = 0;
    for f in text.split(',') {
        if count < fields.len() {
            fields[count] = f;
        }
        count += 1;
    }
    if count < fields.len() {
        return Err((
            Some(LOG_COLUMNS[count]),
            format!(
                "missing: the row has {count} fields, expected {}",
                fields.len()
            ),
        ));
    }
    if count > fields.len() {
        return Err((
            None,
            format!("the row has {count} fields, expected {}", fields.len()),
        ));
    }
    let float = |k: usize| -> Result<f64, FieldError> {
        let s = fields[k];
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err((
                Some(LOG_COLUMNS[k]),
                format!("`{s}` is not a finite number"),
            )),
            Err(_) => Err((Some(LOG_COLUMNS[k]), format!("`{s}` is not a number"))),
        }
    };
    let step = fields[0].parse::<u64>().map_err(|_| {
        (
            Some("step"),
            format!(
                "`{}` is not a step number (a non-negative integer)",
                fields[0]
            ),
        )
    })?;
    let id = fields[2].parse::<u32>().map_err(|_| {
        (
            Some("id"),
            format!(
                "`{}` is not an agent id (an integer 0..=4294967295)",
                fields[2]
            ),
        )
    })?;
    Ok(LogRow {
        step,
        t: float(1)?,
        id,
        pos: [float(3)?, float(4)?, float(5)?],
        vel: [float(6)?, float(7)?, float(8)?],
        centre: [float(9)?, float(10)?, float(11)?],
        r: float(12)?,
        r_spacing: float(13)?,
        r_star: float(14)?,
        r_in: float(15)?,
        r_out: float(16)?,
        gamma: float(17)?,
        lambda: float(18)?,
        dr_avoid: float(19)?,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn row(step: u64, id: u32) -> LogRow {
        LogRow {
            step,
            t: step as f64 * 0.05,
            id,
            pos: [1.0 + id as f64, -2.5, -10.125],
            vel: [0.1, 0.2, -0.3],
            centre: [0.0, 0.0, -10.0],
            r: 3.0,
            r_spacing: 95.0,
            r_star: 80.0,
            r_in: 75.0,
            r_out: 85.0,
            gamma: 1.0,
            lambda: 0.7,
            dr_avoid: 5.0,
        }
    }

    fn write_text(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("formationd-log-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn header_matches_columns() {
        assert_eq!(LOG_COLUMNS.join(","), LOG_HEADER);
    }

    #[test]
    fn written_rows_read_back_and_output_is_deterministic() {
        let rows: Vec<LogRow> = (0..3)
            .flat_map(|s| (1..=2).map(move |i| row(s, i)))
            .collect();
        let write = || {
            let mut w = LogWriter::new(Vec::new()).unwrap();
            for r in &rows {
                w.write_row(r).unwrap();
            }
            w.into_inner().unwrap()
        };
        let a = write();
        assert_eq!(a, write());
        let text = String::from_utf8(a).unwrap();
        assert!(text.starts_with(&format!("{LOG_HEADER}\n0,0.000000,1,2.000000,-2.500000,")));
        let p = write_text("roundtrip.csv", &text);
        let log = read_log(&p).unwrap();
        assert_eq!(log.rows, rows);
        assert_eq!(log.steps.len(), 3);
        assert_eq!(log.agents.len(), 2);
    }

    #[test]
    fn gaps_split_agent_runs() {
        // Agent 2 absent at step 2: two runs.
        let rows = vec![
            row(0, 1),
            row(0, 2),
            row(1, 1),
            row(1, 2),
            row(2, 1),
            row(3, 1),
            row(3, 2),
        ];
        let log = FleetLog::from_rows(rows);
        assert_eq!(log.agent_runs(1).len(), 1);
        let runs = log.agent_runs(2);
        assert_eq!(runs, vec![&[1usize, 3][..], &[6usize][..]]);
    }

    #[test]
    fn bad_number_names_line_and_column() {
        let p = write_text(
            "badnum.csv",
            &format!("{LOG_HEADER}\n0,0,1,1,2,3,0,0,0,0,0,0,1,95,80,75,85,1,1,5\n1,1,1,x,2,3,0,0,0,0,0,0,1,95,80,75,85,1,1,5\n"),
        );
        let e = read_log(&p).unwrap_err().to_string();
        assert!(
            e.contains("badnum.csv:3: column `n`: `x` is not a number"),
            "{e}"
        );
    }

    #[test]
    fn short_row_names_missing_column() {
        let p = write_text(
            "short.csv",
            &format!("{LOG_HEADER}\n0,0,1,1,2,3,0,0,0,0,0,0,1,95,80,75,85,1,1\n"),
        );
        let e = read_log(&p).unwrap_err().to_string();
        assert!(e.contains("short.csv:2: column `dr_avoid`: missing"), "{e}");
    }

    #[test]
    fn header_missing_column_is_named() {
        let p = write_text("hdr.csv", "step,t,id,n,e,d\n");
        let e = read_log(&p).unwrap_err().to_string();
        assert!(
            e.contains("hdr.csv:1: bad header: missing column `vn`"),
            "{e}"
        );
    }

    #[test]
    fn steps_backwards_and_duplicates_are_refused() {
        let mut text = format!("{LOG_HEADER}\n");
        for r in [row(1, 1), row(0, 1)] {
            r.write_csv(&mut string_writer(&mut text)).unwrap();
        }
        let e = read_log(&write_text("back.csv", &text))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("back.csv:3: column `step`: step 0 after step 1"),
            "{e}"
        );

        let mut text = format!("{LOG_HEADER}\n");
        for r in [row(0, 1), row(0, 1)] {
            r.write_csv(&mut string_writer(&mut text)).unwrap();
        }
        let e = read_log(&write_text("dup.csv", &text))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("dup.csv:3: column `id`: agent 1 appears twice in step 0"),
            "{e}"
        );
    }

    #[test]
    fn bom_is_accepted_and_binary_is_refused_with_its_line() {
        let ok = format!("\u{feff}{LOG_HEADER}\n0,0,1,1,2,3,0,0,0,0,0,0,1,95,80,75,85,1,1,5\n");
        assert_eq!(read_log(&write_text("bom.csv", &ok)).unwrap().rows.len(), 1);
        let dir = std::env::temp_dir().join(format!("formationd-log-{}", std::process::id()));
        let p = dir.join("binary.csv");
        let mut bytes =
            format!("{LOG_HEADER}\n0,0,1,1,2,3,0,0,0,0,0,0,1,95,80,75,85,1,1,5\n").into_bytes();
        bytes.extend_from_slice(&[0xff, 0xfe, b'\n']);
        std::fs::write(&p, bytes).unwrap();
        let e = read_log(&p).unwrap_err().to_string();
        assert!(e.contains("binary.csv:3: not UTF-8 text"), "{e}");
    }

    #[test]
    fn blank_line_is_refused_inside_but_not_at_the_end() {
        let row = "0,0,1,1,2,3,0,0,0,0,0,0,1,95,80,75,85,1,1,5";
        let end = format!("{LOG_HEADER}\n{row}\n\n");
        assert_eq!(
            read_log(&write_text("end.csv", &end)).unwrap().rows.len(),
            1
        );
        let inside = format!("{LOG_HEADER}\n\n{row}\n");
        let e = read_log(&write_text("inside.csv", &inside))
            .unwrap_err()
            .to_string();
        assert!(e.contains("inside.csv:2: empty line"), "{e}");
    }

    #[test]
    fn non_finite_and_missing_file_are_errors() {
        let p = write_text(
            "nan.csv",
            &format!("{LOG_HEADER}\n0,0,1,1,2,3,0,0,0,0,0,0,NaN,95,80,75,85,1,1,5\n"),
        );
        let e = read_log(&p).unwrap_err().to_string();
        assert!(
            e.contains("nan.csv:2: column `r`: `NaN` is not a finite number"),
            "{e}"
        );
        let missing = std::env::temp_dir().join("formationd-no-such-log.csv");
        let e = read_log(&missing).unwrap_err().to_string();
        assert!(e.contains("formationd-no-such-log.csv"), "{e}");
    }

    /// A `Write` that appends UTF-8 to a `String` (rows are ASCII).
    fn string_writer(s: &mut String) -> StringWriter<'_> {
        StringWriter(s)
    }

    struct StringWriter<'a>(&'a mut String);

    impl Write for StringWriter<'_> {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            self.0.push_str(std::str::from_utf8(buf).unwrap());
            Ok(buf.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }
}
