//! Checking a batch against its table schema before anything is written.

use super::{SchemaError, TableSchema};
use arrow::array::RecordBatch;

/// Every column present, in order, with the schema's type; no nulls in non-nullable columns.
pub fn check_batch(schema: &TableSchema, batch: &RecordBatch) -> Result<(), SchemaError> {
    let fields = batch.schema_ref().fields();
    if let Some(extra) = fields.iter().find(|f| schema.column(f.name()).is_none()) {
        return Err(schema.mismatch(extra.name(), "column is not in the table's schema".into()));
    }
    for (i, col) in schema.columns.iter().enumerate() {
        let Some((idx, field)) = batch.schema_ref().column_with_name(&col.name) else {
            return Err(schema.mismatch(&col.name, "column is missing from the batch".into()));
        };
        if idx != i {
            return Err(schema.mismatch(
                &col.name,
                format!("column is at position {idx}, the schema has it at {i}"),
            ));
        }
        if field.data_type() != &col.ty.arrow() {
            return Err(schema.mismatch(
                &col.name,
                format!(
                    "type {} in the batch, {} in the schema",
                    field.data_type(),
                    col.ty.name()
                ),
            ));
        }
        let array = batch.column(idx);
        if !col.nullable && array.null_count() > 0 {
            let row = (0..array.len()).find(|&r| array.is_null(r)).unwrap_or(0);
            return Err(schema.mismatch(
                &col.name,
                format!(
                    "{} null value(s) in a non-nullable column (first at batch row {row})",
                    array.null_count()
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schema::SchemaSet;
    use arrow::array::{ArrayRef, Int32Array, Int64Array, StringArray};
    use arrow::datatypes::{Field, Schema};
    use std::sync::Arc;

    fn schema() -> TableSchema {
        let text = "name='t'\nversion=1\ndescription='d'\n\
            [[column]]\nname='a'\ntype='int64'\nunit='1'\ndescription='x'\n\
            [[column]]\nname='b'\ntype='string'\nnullable=true\nunit='-'\ndescription='y'\n";
        SchemaSet::from_texts([("t.toml".to_string(), text.to_string())])
            .unwrap()
            .get("t")
            .unwrap()
            .clone()
    }

    fn batch(cols: Vec<(&str, ArrayRef)>) -> RecordBatch {
        let fields: Vec<Field> = cols
            .iter()
            .map(|(n, a)| Field::new(*n, a.data_type().clone(), true))
            .collect();
        RecordBatch::try_new(
            Arc::new(Schema::new(fields)),
            cols.into_iter().map(|(_, a)| a).collect(),
        )
        .unwrap()
    }

    #[test]
    fn accepts_a_matching_batch() {
        let b = batch(vec![
            ("a", Arc::new(Int64Array::from(vec![1, 2]))),
            ("b", Arc::new(StringArray::from(vec![Some("x"), None]))),
        ]);
        check_batch(&schema(), &b).unwrap();
    }

    #[test]
    fn names_table_and_column_on_mismatch() {
        let s = schema();
        let wrong_type = batch(vec![
            ("a", Arc::new(Int32Array::from(vec![1]))),
            ("b", Arc::new(StringArray::from(vec!["x"]))),
        ]);
        let e = check_batch(&s, &wrong_type).unwrap_err().to_string();
        assert!(
            e.contains("table t") && e.contains("'a'") && e.contains("Int32"),
            "{e}"
        );
        let nulls = batch(vec![
            ("a", Arc::new(Int64Array::from(vec![Some(1), None]))),
            ("b", Arc::new(StringArray::from(vec!["x", "y"]))),
        ]);
        let e = check_batch(&s, &nulls).unwrap_err().to_string();
        assert!(e.contains("'a'") && e.contains("row 1"), "{e}");
        let missing = batch(vec![("a", Arc::new(Int64Array::from(vec![1])))]);
        assert!(check_batch(&s, &missing)
            .unwrap_err()
            .to_string()
            .contains("'b'"));
        let extra = batch(vec![
            ("a", Arc::new(Int64Array::from(vec![1]))),
            ("b", Arc::new(StringArray::from(vec!["x"]))),
            ("c", Arc::new(StringArray::from(vec!["x"]))),
        ]);
        assert!(check_batch(&s, &extra)
            .unwrap_err()
            .to_string()
            .contains("'c'"));
    }
}
