//! Bounds a query puts on integer columns, so that the scan opens only the files whose Delta
//! statistics can hold matching rows. A year of nightly logs is a file per night and
//! partition; a query for last week then opens a week's files, not the year's footers.
//!
//! Only the simplest, safe case is pruned: one `SELECT ... FROM table WHERE ...` without
//! joins, CTEs or set operations, and only by the top-level `AND` conjuncts comparing a
//! column with an integer literal (`<`, `<=`, `=`, `>=`, `>`, `BETWEEN`). Dropping a file
//! then never changes the result: every conjunct must hold for a row to be returned.

use sqlparser::ast::{
    BinaryOperator, Expr, ObjectNamePart, SelectItem, SetExpr, Statement, TableFactor,
    UnaryOperator, Value,
};
use sqlparser::dialect::GenericDialect;
use sqlparser::parser::Parser;

/// `column` lies in `lo..=hi` for every row the query can return.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Bound {
    pub column: String,
    pub lo: i64,
    pub hi: i64,
}

/// The table a query reads alone and the bounds its WHERE puts on its columns (lower-cased
/// names); None when the query is not of the simple form above.
pub fn int_bounds(sql: &str) -> Option<(String, Vec<Bound>)> {
    let statements = Parser::parse_sql(&GenericDialect {}, sql).ok()?;
    let [Statement::Query(q)] = statements.as_slice() else {
        return None;
    };
    if q.with.is_some() {
        return None;
    }
    let SetExpr::Select(select) = q.body.as_ref() else {
        return None;
    };
    let [from] = select.from.as_slice() else {
        return None;
    };
    if !from.joins.is_empty() {
        return None;
    }
    let TableFactor::Table { name, .. } = &from.relation else {
        return None;
    };
    let [ObjectNamePart::Identifier(table)] = name.0.as_slice() else {
        return None;
    };
    // A select alias named like a column could be what WHERE means by that name.
    let aliases: Vec<String> = select
        .projection
        .iter()
        .filter_map(|item| match item {
            SelectItem::ExprWithAlias { alias, .. } => Some(alias.value.to_ascii_lowercase()),
            _ => None,
        })
        .collect();
    let mut bounds: Vec<Bound> = Vec::new();
    let mut conjuncts = vec![select.selection.as_ref()?];
    while let Some(e) = conjuncts.pop() {
        match e {
            Expr::BinaryOp {
                left,
                op: BinaryOperator::And,
                right,
            } => {
                conjuncts.push(left);
                conjuncts.push(right);
            }
            Expr::Nested(inner) => conjuncts.push(inner),
            _ => {
                if let Some(b) = bound(e).filter(|b| !aliases.contains(&b.column)) {
                    match bounds.iter_mut().find(|x| x.column == b.column) {
                        Some(x) => {
                            x.lo = x.lo.max(b.lo);
                            x.hi = x.hi.min(b.hi);
                        }
                        None => bounds.push(b),
                    }
                }
            }
        }
    }
    Some((table.value.to_ascii_lowercase(), bounds))
}

/// The bound one comparison puts on a column, if it is of a form above.
fn bound(e: &Expr) -> Option<Bound> {
    let b = |column: String, lo: i64, hi: i64| Some(Bound { column, lo, hi });
    match e {
        Expr::Between {
            expr,
            negated: false,
            low,
            high,
        } => b(column(expr)?, integer(low)?, integer(high)?),
        Expr::BinaryOp { left, op, right } => {
            // `v < col` is `col > v`.
            let (c, v, op) = match (column(left), integer(right)) {
                (Some(c), Some(v)) => (c, v, op.clone()),
                _ => {
                    let flipped = match op {
                        BinaryOperator::Lt => BinaryOperator::Gt,
                        BinaryOperator::LtEq => BinaryOperator::GtEq,
                        BinaryOperator::Gt => BinaryOperator::Lt,
                        BinaryOperator::GtEq => BinaryOperator::LtEq,
                        BinaryOperator::Eq => BinaryOperator::Eq,
                        _ => return None,
                    };
                    (column(right)?, integer(left)?, flipped)
                }
            };
            match op {
                BinaryOperator::Gt => b(c, v.checked_add(1)?, i64::MAX),
                BinaryOperator::GtEq => b(c, v, i64::MAX),
                BinaryOperator::Lt => b(c, i64::MIN, v.checked_sub(1)?),
                BinaryOperator::LtEq => b(c, i64::MIN, v),
                BinaryOperator::Eq => b(c, v, v),
                _ => None,
            }
        }
        _ => None,
    }
}

fn column(e: &Expr) -> Option<String> {
    match e {
        Expr::Identifier(id) => Some(id.value.to_ascii_lowercase()),
        Expr::Nested(inner) => column(inner),
        _ => None,
    }
}

fn integer(e: &Expr) -> Option<i64> {
    match e {
        Expr::Value(v) => match &v.value {
            Value::Number(text, _) => text.parse().ok(),
            _ => None,
        },
        Expr::UnaryOp {
            op: UnaryOperator::Minus,
            expr,
        } => integer(expr)?.checked_neg(),
        Expr::Nested(inner) => integer(inner),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bounds(sql: &str) -> Option<Vec<(String, i64, i64)>> {
        int_bounds(sql).map(|(_, b)| b.into_iter().map(|b| (b.column, b.lo, b.hi)).collect())
    }

    #[test]
    fn a_range_of_and_conjuncts_bounds_its_column() {
        let (table, _) = int_bounds("SELECT * FROM Sensor_Readings WHERE ts_ns > 0").unwrap();
        assert_eq!(table, "sensor_readings");
        assert_eq!(
            bounds("SELECT kind, count(*) FROM t WHERE ts_ns >= 10 AND ts_ns < 20 AND kind = 'x' GROUP BY kind"),
            Some(vec![("ts_ns".into(), 10, 19)])
        );
        assert_eq!(
            bounds("SELECT * FROM t WHERE (5 <= ts_ns) AND (ts_ns <= 7 AND frame = 3)"),
            Some(vec![("frame".into(), 3, 3), ("ts_ns".into(), 5, 7)])
        );
        assert_eq!(
            bounds("SELECT * FROM t WHERE ts_ns BETWEEN -5 AND 5 AND ts_ns > 0"),
            Some(vec![("ts_ns".into(), 1, 5)])
        );
    }

    #[test]
    fn what_could_change_the_result_is_not_pruned() {
        // OR, NOT BETWEEN, non-integer literals and column-to-column comparisons bound nothing.
        for sql in [
            "SELECT * FROM t WHERE ts_ns > 5 OR ts_ns < 0",
            "SELECT * FROM t WHERE ts_ns NOT BETWEEN 1 AND 2",
            "SELECT * FROM t WHERE ts_ns > 1.5",
            "SELECT * FROM t WHERE ts_ns > '7'",
            "SELECT * FROM t WHERE ts_ns > frame",
            // An alias of the same name could be what WHERE compares.
            "SELECT frame AS ts_ns FROM t WHERE ts_ns > 5",
        ] {
            assert_eq!(bounds(sql), Some(vec![]), "{sql}");
        }
        // Joins, CTEs, unions, several statements and no WHERE: not the simple form.
        for sql in [
            "SELECT * FROM t JOIN u ON t.a = u.a WHERE ts_ns > 5",
            "SELECT * FROM t, u WHERE ts_ns > 5",
            "WITH t AS (SELECT * FROM u) SELECT * FROM t WHERE ts_ns > 5",
            "SELECT * FROM t WHERE ts_ns > 5 UNION ALL SELECT * FROM t",
            "SELECT * FROM t",
            "not sql at all",
        ] {
            assert_eq!(bounds(sql), None, "{sql}");
        }
    }
}
