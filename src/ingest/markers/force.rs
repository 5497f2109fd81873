//! The force tester's log (`time_s,displacement_mm,force_N`, Mecmesin style) and frame times,
//! and the as-of join of a frame time to the log.

use crate::ingest::IngestError;
use std::path::Path;

/// A force log in its own time base (seconds), sorted by time.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ForceLog {
    pub time_s: Vec<f64>,
    pub displacement_mm: Vec<f64>,
    pub force_n: Vec<f64>,
}

/// The load at a frame time, or why there is none.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Load {
    At {
        force_n: f64,
        displacement_mm: f64,
    },
    /// The time is before the first or after the last reading.
    OutsideLog,
    /// No reading at or before the time within the tolerance.
    NoneWithin,
}

fn columns(header: &str, path: &Path) -> Result<[usize; 3], IngestError> {
    let names: Vec<String> = crate::ingest::csvcells::cells(header)
        .iter()
        .map(|c| c.to_ascii_lowercase())
        .collect();
    let find = |wanted: &[&str]| names.iter().position(|n| wanted.contains(&n.as_str()));
    match (
        find(&["time_s", "time"]),
        find(&["displacement_mm", "displacement"]),
        find(&["force_n", "force"]),
    ) {
        (Some(t), Some(d), Some(f)) => Ok([t, d, f]),
        _ => Err(IngestError::new(
            path,
            "line 1",
            format!(
                "a force log needs time_s, displacement_mm and force_N columns, found '{header}'"
            ),
        )),
    }
}

impl ForceLog {
    /// Reads a force log; a line that does not parse is an error naming it.
    pub fn read(path: &Path) -> Result<ForceLog, IngestError> {
        let mut lines = crate::ingest::csvcells::lines(path)?.filter(|l| {
            l.as_ref()
                .map_or(true, |(_, l)| !l.trim().is_empty() && !l.starts_with('#'))
        });
        let Some((_, header)) = lines.next().transpose()? else {
            return Err(IngestError::new(path, "file", "the force log is empty"));
        };
        let [t, d, f] = columns(&header, path)?;
        let mut log = ForceLog::default();
        for line in lines {
            let (no, line) = line?;
            let cells = crate::ingest::csvcells::cells(&line);
            let num = |c: usize| cells.get(c).and_then(|v| v.parse::<f64>().ok());
            match (num(t), num(d), num(f)) {
                (Some(t), Some(d), Some(f)) => {
                    log.time_s.push(t);
                    log.displacement_mm.push(d);
                    log.force_n.push(f);
                }
                _ => {
                    return Err(IngestError::new(
                        path,
                        format!("line {no}"),
                        format!("'{line}' is not time_s, displacement_mm, force_N"),
                    ))
                }
            }
        }
        if log.time_s.windows(2).any(|w| w[1] < w[0]) {
            return Err(IngestError::new(
                path,
                "file",
                "force log times go backwards",
            ));
        }
        Ok(log)
    }

    /// The last reading at or before `t_s`, if within `tolerance_s` of it.
    pub fn at(&self, t_s: f64, tolerance_s: f64) -> Load {
        let (Some(&first), Some(&last)) = (self.time_s.first(), self.time_s.last()) else {
            return Load::OutsideLog;
        };
        if t_s < first || t_s > last {
            return Load::OutsideLog;
        }
        let i = self.time_s.partition_point(|&x| x <= t_s) - 1;
        if t_s - self.time_s[i] > tolerance_s {
            return Load::NoneWithin;
        }
        Load::At {
            force_n: self.force_n[i],
            displacement_mm: self.displacement_mm[i],
        }
    }
}

/// Frame times from a CSV `frame,time_s`.
pub fn read_frame_times(path: &Path) -> Result<Vec<(i32, f64)>, IngestError> {
    let mut out = Vec::new();
    for line in crate::ingest::csvcells::lines(path)?.skip(1) {
        let (no, line) = line?;
        if line.trim().is_empty() {
            continue;
        }
        let cells = crate::ingest::csvcells::cells(&line);
        match (
            cells.first().and_then(|c| c.parse::<i32>().ok()),
            cells.get(1).and_then(|c| c.parse::<f64>().ok()),
        ) {
            (Some(f), Some(t)) if cells.len() == 2 => out.push((f, t)),
            _ => {
                return Err(IngestError::new(
                    path,
                    format!("line {no}"),
                    format!("'{line}' is not frame,time_s"),
                ))
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn as_of_join_with_a_tolerance() {
        let log = ForceLog {
            time_s: vec![0.0, 0.02, 0.04, 1.0],
            displacement_mm: vec![0.0, 0.1, 0.2, 0.3],
            force_n: vec![0.0, 1.0, 2.0, 3.0],
        };
        assert_eq!(
            log.at(0.03, 0.05),
            Load::At {
                force_n: 1.0,
                displacement_mm: 0.1
            }
        );
        assert_eq!(log.at(0.5, 0.05), Load::NoneWithin);
        assert_eq!(log.at(-0.1, 0.05), Load::OutsideLog);
        assert_eq!(log.at(1.01, 0.05), Load::OutsideLog);
    }
}
