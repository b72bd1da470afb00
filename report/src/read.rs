//! Reading Parquet tables into plain columns. Types are checked against the file's schema
//! (so an empty file with a wrong column still fails) and widened where that loses nothing
//! a report shows (any integer to Int64, any float to Float64, string views and
//! dictionaries to strings), so files written by other Arrow writers are read too.

use crate::error::ReportError;
use arrow::array::{Array, ArrayRef, AsArray, RecordBatch};
use arrow::compute::cast;
use arrow::datatypes::{DataType, Float64Type, Int64Type, SchemaRef};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::path::{Path, PathBuf};

/// A whole Parquet file in memory (report inputs are small summaries).
pub(crate) struct Table {
    path: PathBuf,
    schema: SchemaRef,
    batches: Vec<RecordBatch>,
}

type Result<T> = std::result::Result<T, ReportError>;

/// The kinds of column a report reads, with the Arrow types each accepts.
#[derive(Clone, Copy)]
enum Kind {
    Str,
    Int,
    Float,
    Bool,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Str => "Utf8",
            Kind::Int => "Int64",
            Kind::Float => "Float64",
            Kind::Bool => "Boolean",
        }
    }

    fn target(self) -> DataType {
        match self {
            Kind::Str => DataType::Utf8,
            Kind::Int => DataType::Int64,
            Kind::Float => DataType::Float64,
            Kind::Bool => DataType::Boolean,
        }
    }

    fn accepts(self, t: &DataType) -> bool {
        // An all-null column may be written with the Null type; it reads as all missing.
        if *t == DataType::Null {
            return true;
        }
        match self {
            Kind::Str => is_string(t),
            Kind::Int => t.is_integer(),
            Kind::Float => t.is_floating() || t.is_integer(),
            Kind::Bool => *t == DataType::Boolean,
        }
    }
}

fn is_string(t: &DataType) -> bool {
    match t {
        DataType::Utf8 | DataType::LargeUtf8 | DataType::Utf8View => true,
        DataType::Dictionary(_, v) => is_string(v),
        _ => false,
    }
}

impl Table {
    /// Reads every batch of the file at `path`.
    pub fn open(path: &Path) -> Result<Table> {
        let file = std::fs::File::open(path).map_err(|e| ReportError::io(path, e))?;
        let pq = |source| ReportError::Parquet {
            path: path.to_path_buf(),
            source,
        };
        let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq)?;
        let schema = builder.schema().clone();
        let reader = builder.build().map_err(pq)?;
        let batches = reader
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|source| ReportError::Arrow {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Table {
            path: path.to_path_buf(),
            schema,
            batches,
        })
    }

    /// The column `name` of every batch, cast to the kind's Arrow type.
    fn arrays(&self, name: &str, kind: Kind) -> Result<Vec<ArrayRef>> {
        let (idx, field) =
            self.schema
                .column_with_name(name)
                .ok_or_else(|| ReportError::MissingColumn {
                    path: self.path.clone(),
                    column: name.to_string(),
                })?;
        if !kind.accepts(field.data_type()) {
            return Err(self.wrong_type(name, kind, field.data_type()));
        }
        let target = kind.target();
        self.batches
            .iter()
            .map(|b| {
                cast(b.column(idx), &target).map_err(|source| ReportError::Arrow {
                    path: self.path.clone(),
                    source,
                })
            })
            .collect()
    }

    fn wrong_type(&self, name: &str, kind: Kind, found: &DataType) -> ReportError {
        ReportError::ColumnType {
            path: self.path.clone(),
            column: name.to_string(),
            expected: kind.name(),
            found: found.to_string(),
        }
    }

    /// Applies `get` to each cast array; `None` from `get` means the cast did not give the
    /// expected array type, which `cast` rules out but is reported rather than assumed.
    fn values<T>(
        &self,
        name: &str,
        kind: Kind,
        get: impl Fn(&dyn Array) -> Option<Vec<Option<T>>>,
    ) -> Result<Vec<Option<T>>> {
        let mut out = Vec::new();
        for a in self.arrays(name, kind)? {
            let v = get(a.as_ref()).ok_or_else(|| self.wrong_type(name, kind, a.data_type()))?;
            out.extend(v);
        }
        Ok(out)
    }

    pub fn strings(&self, name: &str) -> Result<Vec<Option<String>>> {
        self.values(name, Kind::Str, |a| {
            a.as_string_opt::<i32>()
                .map(|s| s.iter().map(|v| v.map(str::to_string)).collect())
        })
    }

    pub fn ints(&self, name: &str) -> Result<Vec<Option<i64>>> {
        self.values(name, Kind::Int, |a| {
            a.as_primitive_opt::<Int64Type>()
                .map(|p| p.iter().collect())
        })
    }

    pub fn floats(&self, name: &str) -> Result<Vec<Option<f64>>> {
        self.values(name, Kind::Float, |a| {
            a.as_primitive_opt::<Float64Type>()
                .map(|p| p.iter().collect())
        })
    }

    pub fn bools(&self, name: &str) -> Result<Vec<Option<bool>>> {
        self.values(name, Kind::Bool, |a| {
            a.as_boolean_opt().map(|p| p.iter().collect())
        })
    }

    /// A column that must have a value in every row.
    pub fn required<T>(&self, name: &str, values: Vec<Option<T>>) -> Result<Vec<T>> {
        values
            .into_iter()
            .enumerate()
            .map(|(row, v)| {
                v.ok_or_else(|| ReportError::Null {
                    path: self.path.clone(),
                    column: name.to_string(),
                    row,
                })
            })
            .collect()
    }

    pub fn req_strings(&self, name: &str) -> Result<Vec<String>> {
        self.required(name, self.strings(name)?)
    }

    pub fn req_ints(&self, name: &str) -> Result<Vec<i64>> {
        self.required(name, self.ints(name)?)
    }

    pub fn req_floats(&self, name: &str) -> Result<Vec<f64>> {
        self.required(name, self.floats(name)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{Float32Array, Int32Array, StringArray};
    use arrow::datatypes::{Field, Schema};
    use parquet::arrow::ArrowWriter;
    use std::sync::Arc;

    fn write(path: &Path, cols: Vec<(&str, ArrayRef)>) {
        let fields: Vec<Field> = cols
            .iter()
            .map(|(n, a)| Field::new(*n, a.data_type().clone(), true))
            .collect();
        let schema = Arc::new(Schema::new(fields));
        let b = RecordBatch::try_new(schema.clone(), cols.into_iter().map(|c| c.1).collect())
            .expect("batch");
        let mut w =
            ArrowWriter::try_new(std::fs::File::create(path).expect("create"), schema, None)
                .expect("writer");
        w.write(&b).expect("write");
        w.close().expect("close");
    }

    #[test]
    fn widens_narrow_types_and_reports_nulls_with_row() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("t.parquet");
        write(
            &p,
            vec![
                ("i", Arc::new(Int32Array::from(vec![Some(1), None]))),
                ("f", Arc::new(Float32Array::from(vec![0.5, 2.0]))),
                ("s", Arc::new(StringArray::from(vec!["a", "b"]))),
            ],
        );
        let t = Table::open(&p).expect("open");
        assert_eq!(t.ints("i").expect("i"), vec![Some(1), None]);
        assert_eq!(t.floats("f").expect("f"), vec![Some(0.5), Some(2.0)]);
        assert_eq!(t.floats("i").expect("int as float"), vec![Some(1.0), None]);
        let e = t.req_ints("i").expect_err("null").to_string();
        assert!(e.contains("column `i` row 1"), "{e}");
        let e = t.ints("s").expect_err("type").to_string();
        assert!(
            e.contains("t.parquet") && e.contains("`s`") && e.contains("Int64"),
            "{e}"
        );
        let e = t.bools("nope").expect_err("missing").to_string();
        assert!(e.contains("missing column `nope`"), "{e}");
    }

    #[test]
    fn garbage_file_is_a_parquet_error_naming_it() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("bad.parquet");
        std::fs::write(&p, b"not parquet").expect("write");
        let e = Table::open(&p).err().expect("error").to_string();
        assert!(e.contains("bad.parquet") && e.contains("Parquet"), "{e}");
    }
}
