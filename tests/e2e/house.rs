//! The house keeps its shape: the models build without the archive, Parquet, polars or clap,
//! and the command line parses and prints (no archive commit, no SQL of its own).

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Rust source with its comments and the text of its string literals taken out, so that a
/// word found is code (`"committed archive version"` is printing, `Txn::commit` is not).
fn code_only(src: &str) -> String {
    let b = src.as_bytes();
    let (mut out, mut i) = (String::with_capacity(src.len()), 0);
    while i < b.len() {
        match (b[i], b.get(i + 1)) {
            (b'/', Some(b'/')) => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            (b'r', Some(b'"' | b'#'))
                if i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_') =>
            {
                let hashes = b[i + 1..].iter().take_while(|&&c| c == b'#').count();
                let close: Vec<u8> = std::iter::once(b'"')
                    .chain(std::iter::repeat_n(b'#', hashes))
                    .collect();
                i += 2 + hashes;
                while i < b.len() && !b[i..].starts_with(&close) {
                    i += 1;
                }
                i += close.len();
                out.push_str("\"\"");
            }
            (b'"', _) => {
                i += 1;
                while i < b.len() && b[i] != b'"' {
                    i += if b[i] == b'\\' { 2 } else { 1 };
                }
                i += 1;
                out.push_str("\"\"");
            }
            (b'\'', _) if b.get(i + 2) == Some(&b'\'') => {
                // A character literal such as '"'.
                i += 3;
            }
            (c, _) => {
                out.push(c as char);
                i += 1;
            }
        }
    }
    out
}

fn words(code: &str) -> impl Iterator<Item = &str> {
    code.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
        .filter(|w| !w.is_empty())
}

#[test]
fn the_models_crate_builds_without_the_archive_parquet_polars_or_clap() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let o = Command::new(cargo)
        .current_dir(root())
        .args(["tree", "--offline", "--locked", "-p", "florarch-models"])
        .args(["-e", "normal", "--prefix", "none", "--format", "{p}"])
        .output()
        .expect("cargo runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let tree = String::from_utf8(o.stdout).unwrap();
    let crates: Vec<&str> = tree.lines().filter_map(|l| l.split(' ').next()).collect();
    assert!(
        crates.contains(&"rand"),
        "cargo tree lists the models' crates:\n{tree}"
    );
    for forbidden in [
        "florarch",
        "deltalake",
        "arrow",
        "parquet",
        "polars",
        "clap",
        "tokio",
        "object_store",
    ] {
        assert!(
            !crates.contains(&forbidden),
            "florarch-models depends on {forbidden}; the models must build without it:\n{tree}"
        );
    }
}

#[test]
fn the_command_line_names_no_transaction_commits_nothing_and_writes_no_sql() {
    let mut files = vec![];
    rust_files(&root().join("src/cli"), &mut files);
    assert!(files.len() > 5, "src/cli holds the command line");
    for f in files {
        let src = std::fs::read_to_string(&f).unwrap();
        let code = code_only(&src);
        for w in words(&code) {
            assert!(
                w != "Txn" && !w.starts_with("commit"),
                "{} names {w}: an archive commit belongs in the library, which the command calls",
                f.display()
            );
        }
        for sql in ["SELECT ", "INSERT ", "DELETE FROM"] {
            assert!(
                !src.contains(sql),
                "{} holds SQL ({}): queries belong in the library",
                f.display(),
                sql.trim()
            );
        }
    }
}

#[test]
fn code_only_keeps_code_and_drops_comments_and_strings() {
    let code = code_only(
        "let t = Txn::begin(); // commit here\nprintln!(\"committed {v}\", r\"commit\", '\"');",
    );
    let found: Vec<&str> = words(&code).collect();
    assert!(found.contains(&"Txn") && found.contains(&"begin") && found.contains(&"println"));
    assert!(!found.iter().any(|w| w.starts_with("commit")), "{code}");
}
