//! Seeded mutations of a file's bytes: what damaged, hand-edited and crafted files look like.

use rand::rngs::StdRng;
use rand::Rng;

/// A mutated copy of `original` and what was done to it (for the report of a finding).
pub fn mutate(rng: &mut StdRng, original: &[u8], text: bool) -> (Vec<u8>, String) {
    let mut b = original.to_vec();
    // One to three mutations on top of each other.
    let rounds = rng.random_range(1..=3);
    let mut done = Vec::new();
    for _ in 0..rounds {
        let what = if text && rng.random_bool(0.6) {
            text_edit(rng, &mut b)
        } else {
            byte_edit(rng, &mut b)
        };
        done.push(what);
    }
    (b, done.join(", "))
}

fn at(rng: &mut StdRng, len: usize) -> usize {
    if len == 0 {
        0
    } else {
        rng.random_range(0..len)
    }
}

/// Flips, overwrites, cuts, splices and huge counts anywhere (headers more often).
fn byte_edit(rng: &mut StdRng, b: &mut Vec<u8>) -> String {
    let n = b.len();
    // Headers hold the counts and offsets: aim at the first 4 KB half of the time.
    let near = |rng: &mut StdRng| {
        if rng.random_bool(0.5) {
            at(rng, n.min(4096))
        } else {
            at(rng, n)
        }
    };
    match rng.random_range(0..7) {
        0 => {
            let k = rng.random_range(1..=8);
            for _ in 0..k {
                let i = near(rng);
                if i < b.len() {
                    b[i] ^= 1 << rng.random_range(0..8);
                }
            }
            format!("{k} bit flips")
        }
        1 => {
            let i = near(rng);
            let v = [0x00, 0xFF, 0x7F, 0x80][rng.random_range(0..4)];
            if i < b.len() {
                b[i] = v;
            }
            format!("byte {i} = {v:#x}")
        }
        2 => {
            let cut = at(rng, n);
            b.truncate(cut);
            format!("cut at byte {cut}")
        }
        3 => {
            // A run of the file copied over another place (a misplaced page or block).
            let len = rng.random_range(1..=n.clamp(1, 2048));
            let from = at(rng, n.saturating_sub(len));
            let to = at(rng, n.saturating_sub(len));
            if from + len <= n && to + len <= n {
                let chunk = b[from..from + len].to_vec();
                b[to..to + len].copy_from_slice(&chunk);
            }
            format!("{len} bytes from {from} copied to {to}")
        }
        4 => {
            let len = rng.random_range(1..=n.clamp(1, 4096));
            let from = at(rng, n.saturating_sub(len));
            let chunk = b[from..(from + len).min(n)].to_vec();
            let to = at(rng, n);
            b.splice(to..to, chunk);
            format!("{len} bytes from {from} inserted at {to}")
        }
        5 => {
            // A huge count or length: 4 or 8 bytes of a header field.
            let i = near(rng);
            let wide = rng.random_bool(0.5);
            let v: u64 = [
                u64::MAX,
                1 << 40,
                1_000_000_000_000,
                u32::MAX as u64,
                1 << 31,
            ][rng.random_range(0..5)];
            let bytes = v.to_le_bytes();
            let w = if wide { 8 } else { 4 };
            for k in 0..w {
                if i + k < b.len() {
                    b[i + k] = bytes[k];
                }
            }
            format!("{w} bytes at {i} = {v}")
        }
        _ => {
            let len = rng.random_range(1..=64);
            let to = at(rng, n);
            let junk: Vec<u8> = (0..len).map(|_| rng.random()).collect();
            b.splice(to..to, junk);
            format!("{len} random bytes inserted at {to}")
        }
    }
}

/// Edits of a text file as people and failing loggers make them.
fn text_edit(rng: &mut StdRng, b: &mut Vec<u8>) -> String {
    let text = String::from_utf8_lossy(b).into_owned();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let nl = lines.len();
    let what = match rng.random_range(0..10) {
        0 if nl > 0 => {
            let i = at(rng, nl);
            lines.remove(i);
            format!("line {} removed", i + 1)
        }
        1 if nl > 0 => {
            let i = at(rng, nl);
            let l = lines[i].clone();
            lines.insert(i, l);
            format!("line {} doubled", i + 1)
        }
        2 if nl > 1 => {
            let (i, j) = (at(rng, nl), at(rng, nl));
            lines.swap(i, j);
            format!("lines {} and {} swapped", i + 1, j + 1)
        }
        3 if nl > 0 => {
            // A number replaced by an extreme or broken one.
            let i = at(rng, nl);
            let v = [
                "1e308",
                "-1e308",
                "99999999999999999999999",
                "NaN",
                "inf",
                "",
                "-0",
                "0x10",
            ][rng.random_range(0..8)];
            let cells: Vec<&str> = lines[i].split(',').collect();
            let k = at(rng, cells.len());
            let mut cells: Vec<String> = cells.into_iter().map(String::from).collect();
            cells[k] = v.to_string();
            lines[i] = cells.join(",");
            format!("line {} cell {} = '{v}'", i + 1, k + 1)
        }
        4 if nl > 0 => {
            let i = at(rng, nl);
            let pos = at(rng, lines[i].len() + 1);
            let pos = (0..=pos)
                .rev()
                .find(|p| lines[i].is_char_boundary(*p))
                .unwrap_or(0);
            lines[i].insert(pos, '"');
            format!("a quote in line {}", i + 1)
        }
        5 => {
            match lines.first_mut() {
                Some(first) => first.insert(0, '\u{feff}'),
                None => lines.push("\u{feff}".into()),
            }
            "a UTF-8 BOM".into()
        }
        6 if nl > 0 => {
            let i = at(rng, nl);
            lines[i].push('\0');
            format!("a NUL in line {}", i + 1)
        }
        7 if nl > 0 => {
            let i = at(rng, nl);
            lines[i].push_str(&"9".repeat((1 << 20) + 7));
            format!("line {} longer than 1 MiB", i + 1)
        }
        8 if nl > 0 => {
            let i = at(rng, nl);
            lines[i] = lines[i].replace(',', ",,");
            format!("empty cells in line {}", i + 1)
        }
        _ => {
            // CRLF line ends throughout.
            *b = lines.join("\r\n").into_bytes();
            b.extend_from_slice(b"\r\n");
            return "CRLF line ends".into();
        }
    };
    *b = lines.join("\n").into_bytes();
    if rng.random_bool(0.8) {
        b.push(b'\n');
    }
    what
}
