//! Output names of unaliased select expressions, as DuckDB and PostgreSQL users expect.
//!
//! polars names an unaliased expression after the column it reads, so
//! `SELECT count(*), sum(x), min(x) FROM points` fails with "duplicate output name 'x'". Before
//! the query reaches polars, every unaliased expression that is not a plain column gets the
//! name DuckDB gives it — its own text (`sum(x)`, `min(x)`, `(x + 1)`), and `count_star()`
//! for `count(*)` — and a name that repeats an earlier output name of the same select (two
//! tables' `marker_id` in a join) gets `_1`, `_2`, ... appended, as DuckDB does when it
//! stores such a result.

use sqlparser::ast::{
    Expr, FunctionArguments, Ident, OrderByKind, Query, SelectItem, SetExpr, Statement, TableFactor,
};
use sqlparser::dialect::GenericDialect;
use sqlparser::parser::Parser;

/// `sql` with the names above given as aliases; `sql` unchanged when it does not parse here
/// (polars then reports the error) or needs no alias.
pub fn name_outputs(sql: &str) -> String {
    let Ok(mut statements) = Parser::parse_sql(&GenericDialect {}, sql) else {
        return sql.to_string();
    };
    let mut changed = false;
    for s in &mut statements {
        if let Statement::Query(q) = s {
            changed |= query(q);
        }
    }
    if !changed {
        return sql.to_string();
    }
    statements
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join("; ")
}

fn query(q: &mut Query) -> bool {
    let mut changed = false;
    if let Some(with) = &mut q.with {
        for cte in &mut with.cte_tables {
            changed |= query(&mut cte.query);
        }
    }
    let mut aliases = Vec::new();
    changed |= set_expr(&mut q.body, &mut aliases);
    // `ORDER BY count(*)` over the select's `count(*) AS "count_star()"`: order by the
    // output column, as the unaliased query did.
    if let Some(OrderByKind::Expressions(items)) = q.order_by.as_mut().map(|o| &mut o.kind) {
        for item in items {
            let text = item.expr.to_string();
            if let Some((_, alias)) = aliases.iter().find(|(e, _)| *e == text) {
                item.expr = Expr::Identifier(alias.clone());
                changed = true;
            }
        }
    }
    changed
}

/// Names the outputs of `body`; `aliases` gets (expression text, alias) of the top select.
fn set_expr(body: &mut SetExpr, aliases: &mut Vec<(String, Ident)>) -> bool {
    match body {
        SetExpr::Select(select) => {
            let mut changed = false;
            for t in &mut select.from {
                changed |= table(&mut t.relation);
                for j in &mut t.joins {
                    changed |= table(&mut j.relation);
                }
            }
            changed | projection(&mut select.projection, aliases)
        }
        SetExpr::Query(q) => query(q),
        // The names of a union are its first branch's.
        SetExpr::SetOperation { left, right, .. } => {
            set_expr(left, aliases) | set_expr(right, &mut Vec::new())
        }
        _ => false,
    }
}

fn table(t: &mut TableFactor) -> bool {
    match t {
        TableFactor::Derived { subquery, .. } => query(subquery),
        _ => false,
    }
}

fn projection(items: &mut [SelectItem], aliases: &mut Vec<(String, Ident)>) -> bool {
    let mut used: Vec<String> = Vec::new();
    let mut changed = false;
    for item in items.iter_mut() {
        let (name, generated) = match item {
            SelectItem::UnnamedExpr(Expr::Identifier(i)) => (i.value.clone(), false),
            SelectItem::UnnamedExpr(Expr::CompoundIdentifier(parts)) => match parts.last() {
                Some(i) => (i.value.clone(), false),
                None => continue,
            },
            SelectItem::UnnamedExpr(e) => (duckdb_name(e), true),
            SelectItem::ExprWithAlias { alias, .. } => (alias.value.clone(), false),
            // A wildcard's names are the tables'; they are not known here.
            _ => continue,
        };
        let mut unique = name.clone();
        let mut k = 0;
        while used.iter().any(|u| u.eq_ignore_ascii_case(&unique)) {
            k += 1;
            unique = format!("{name}_{k}");
        }
        if generated || unique != name {
            let expr = match item {
                SelectItem::UnnamedExpr(e) => e.clone(),
                SelectItem::ExprWithAlias { expr, .. } => expr.clone(),
                _ => unreachable!("only expressions are named"),
            };
            let alias = Ident::with_quote('"', unique.clone());
            aliases.push((expr.to_string(), alias.clone()));
            *item = SelectItem::ExprWithAlias { expr, alias };
            changed = true;
        }
        used.push(unique);
    }
    changed
}

/// DuckDB's name of an unaliased expression: its text, `count_star()` for `count(*)`.
fn duckdb_name(e: &Expr) -> String {
    if let Expr::Function(f) = e {
        let is_count = f.name.to_string().eq_ignore_ascii_case("count");
        let star = match &f.args {
            FunctionArguments::List(l) => l.args.len() == 1 && l.args[0].to_string() == "*",
            _ => false,
        };
        if is_count && star {
            return "count_star()".into();
        }
    }
    e.to_string()
}

#[cfg(test)]
mod tests {
    use super::name_outputs;

    #[test]
    fn unaliased_expressions_get_duckdb_names_and_duplicates_a_suffix() {
        let got = name_outputs("SELECT count(*), sum(x), min(x), x FROM points");
        assert_eq!(
            got,
            "SELECT count(*) AS \"count_star()\", sum(x) AS \"sum(x)\", min(x) AS \"min(x)\", x FROM points"
        );
        let got = name_outputs("SELECT a.id, b.id, a.x + 1 FROM t AS a JOIN t AS b ON a.k = b.k");
        assert!(got.contains("b.id AS \"id_1\""), "{got}");
        assert!(got.contains("a.x + 1 AS \"a.x + 1\""), "{got}");
        // ORDER BY an unaliased expression orders by its output column.
        let got = name_outputs("SELECT s, count(*) FROM t GROUP BY s ORDER BY count(*) DESC");
        assert!(got.ends_with("ORDER BY \"count_star()\" DESC"), "{got}");
        // Aliased and plain queries are left as written.
        let plain = "SELECT x AS y, count(*) AS n FROM points GROUP BY x";
        assert_eq!(name_outputs(plain), plain);
        // Inside CTEs and derived tables too.
        let got = name_outputs(
            "WITH c AS (SELECT max(x) FROM p) SELECT * FROM (SELECT min(y) FROM p) AS d",
        );
        assert!(
            got.contains("max(x) AS \"max(x)\"") && got.contains("min(y) AS \"min(y)\""),
            "{got}"
        );
    }
}
