//! The report's HTML: one self-contained page (inline CSS and SVG; no script, no font and no
//! file from the network), so that it opens from disk in any browser and can be mailed.

use polars::prelude::DataFrame;
use std::fmt::Write;

/// Text made safe inside HTML.
/// A table row of `cells`, each escaped.
pub fn row(cells: &[String]) -> String {
    let cells: String = cells
        .iter()
        .map(|c| format!("<td>{}</td>", escape(c)))
        .collect();
    format!("<tr>{cells}</tr>")
}

pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Characters a table cell shows.
const LONG_CELL: usize = 60;

/// A query's rows as an HTML table (nulls blank, long texts cut).
pub fn table(df: &DataFrame) -> String {
    let mut out = String::from("<table><thead><tr>");
    for name in df.get_column_names() {
        let _ = write!(out, "<th>{}</th>", escape(name.as_str()));
    }
    out.push_str("</tr></thead><tbody>");
    for i in 0..df.height() {
        out.push_str("<tr>");
        for c in df.columns() {
            let cell = match c.get(i) {
                Ok(polars::prelude::AnyValue::Null) | Err(_) => String::new(),
                Ok(polars::prelude::AnyValue::String(s)) => s.to_string(),
                Ok(polars::prelude::AnyValue::StringOwned(s)) => s.to_string(),
                Ok(v) => v.to_string(),
            };
            // A long text (a trait's note, an error) is cut, whole in its tooltip: one cell
            // must not stretch a row over the screen.
            if cell.chars().count() > LONG_CELL {
                let cut: String = cell.chars().take(LONG_CELL - 1).collect();
                let _ = write!(
                    out,
                    "<td title=\"{}\">{}…</td>",
                    escape(&cell),
                    escape(&cut)
                );
            } else {
                let _ = write!(out, "<td>{}</td>", escape(&cell));
            }
        }
        out.push_str("</tr>");
    }
    out.push_str("</tbody></table>");
    out
}

/// One section of the page: its id, heading and body.
pub struct Section {
    pub id: &'static str,
    pub title: &'static str,
    pub body: String,
}

const STYLE: &str = "body{font-family:sans-serif;max-width:1100px;margin:1em auto;padding:0 1em;color:#222}\
h1{font-size:1.5em}h2{border-bottom:1px solid #ccc;margin-top:2em}h3{font-size:1.05em;margin-bottom:.3em}\
table{border-collapse:collapse;font-size:.85em;margin:.5em 0}td,th{border:1px solid #ddd;padding:2px 6px;text-align:left}\
th{background:#f4f4f4}.note{color:#555;font-size:.9em}.bad{color:#b00}nav a{margin-right:1em}\
figure{margin:.5em 0}svg{max-width:100%;height:auto}";

/// The whole page.
pub fn document(title: &str, header: &str, sections: &[Section]) -> String {
    let mut out = String::new();
    let _ = write!(
        out,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{STYLE}</style></head><body><h1>{}</h1>{header}<nav>",
        escape(title),
        escape(title)
    );
    for s in sections {
        let _ = write!(out, "<a href=\"#{}\">{}</a>", s.id, escape(s.title));
    }
    out.push_str("</nav>");
    for s in sections {
        let _ = write!(
            out,
            "<section id=\"{}\"><h2>{}</h2>{}</section>",
            s.id,
            escape(s.title),
            s.body
        );
    }
    out.push_str("</body></html>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_escaped_and_tables_keep_every_cell() {
        assert_eq!(escape("<a & 'b'>"), "&lt;a &amp; &#39;b&#39;&gt;");
        let df = polars::df!("name" => ["<x>", "y"], "n" => [Some(1i64), None]).unwrap();
        let t = table(&df);
        assert!(t.contains("<th>name</th><th>n</th>"), "{t}");
        assert!(t.contains("<td>&lt;x&gt;</td><td>1</td>"), "{t}");
        assert!(t.contains("<td>y</td><td></td>"), "{t}");
        let long = "fragmented: ".repeat(10);
        let df = polars::df!("note" => [long.as_str()]).unwrap();
        let t = table(&df);
        assert!(t.contains(&format!("title=\"{long}\"")), "{t}");
        assert!(t.contains(&format!(">{}…</td>", &long[..59])), "{t}");
    }
}
