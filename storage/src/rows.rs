//! Typed rows of the tables and their columnar buffers. A row is plain borrowed data; [`RowBuffer`] appends rows
//! into Arrow builders and finishes them as a `RecordBatch`; [`BatchRows`] reads rows back out of a batch.

use std::sync::Arc;

use arrow_array::builder::{
    BooleanBuilder, Float32Builder, Float64Builder, Int64Builder, StringBuilder, UInt16Builder, UInt32Builder,
    UInt64Builder,
};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int64Type, UInt16Type, UInt32Type, UInt64Type};
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeBinaryArray, FixedSizeListArray, Float32Array, PrimitiveArray,
    RecordBatch, StringArray,
};
use arrow_buffer::Buffer;
use arrow_schema::{DataType, Field, SchemaRef};

use crate::error::{Result, StorageError};
use crate::schema::{ColumnKind, Table};
use crate::spaces::{Action, Spaces, Value, ValueStorage};

macro_rules! labels {
    ($(#[$m:meta])* $name:ident { $($variant:ident => $text:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum $name { $($variant),+ }
        impl $name {
            pub const ALL: &'static [$name] = &[$($name::$variant),+];
            pub fn as_str(self) -> &'static str { match self { $($name::$variant => $text),+ } }
            pub fn parse(s: &str) -> Option<$name> { match s { $($text => Some($name::$variant),)+ _ => None } }
        }
        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result { f.write_str(self.as_str()) }
        }
    };
}

labels!(
    /// The phase of a task a step belongs to.
    Phase { Warmup => "warmup", Train => "train" }
);
labels!(
    /// Who chose an action (steps, episodes) or which learner a checkpoint belongs to.
    Learner { Fast => "fast", Meta => "meta", Fresh => "fresh", Random => "random" }
);
labels!(
    /// How an evaluation chose actions.
    EvalMode { Greedy => "greedy", Stochastic => "stochastic" }
);

/// One environment step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepRow<'a> {
    pub index: u64,
    pub episode_index: u64,
    pub frame_index: u32,
    pub task_index: u16,
    pub task_position: u16,
    pub task_name: &'a str,
    pub task_step: u64,
    pub phase: Phase,
    pub learner: Learner,
    pub seed: u64,
    pub observation: Value<'a>,
    pub action: Action<'a>,
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
}

/// One finished episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeRow<'a> {
    pub episode_index: u64,
    pub task_index: u16,
    pub task_position: u16,
    pub task_name: &'a str,
    pub phase: Phase,
    pub learner: Learner,
    pub seed: u64,
    pub reset_seed: Option<u64>,
    pub start_index: u64,
    pub length: u32,
    pub episode_return: f64,
    pub success: Option<bool>,
    pub terminated: bool,
    pub truncated: bool,
    pub final_observation: Value<'a>,
}

/// One evaluation episode of a checkpoint on a task.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalRow<'a> {
    pub checkpoint_role: Learner,
    pub checkpoint_task_position: u16,
    pub eval_task_position: u16,
    pub eval_task_index: u16,
    pub eval_task_name: &'a str,
    pub episode: u32,
    pub mode: EvalMode,
    pub seed: u64,
    pub episode_return: f64,
    pub length: u32,
    pub success: Option<bool>,
    /// An intermediate checkpoint's step within its task; None for the checkpoint at the task's end.
    pub checkpoint_step: Option<u64>,
}

/// One sample of a meta buffer.
#[derive(Clone, Debug, PartialEq)]
pub struct MetaRow<'a> {
    pub after_task: u16,
    pub source_task_position: u16,
    pub source_task_index: u16,
    pub source_index: u64,
    pub observation: Value<'a>,
    pub action: Action<'a>,
}

/// A row of one of the tables: how it goes into a [`RowBuffer`] and comes out of a [`BatchRows`].
pub trait Row<'a>: Sized {
    const TABLE: Table;
    /// The row's observation and action values, checked against the spaces before anything is appended.
    fn payload(&self) -> (Option<Value<'_>>, Option<Action<'_>>);
    fn push(&self, out: &mut RowPush<'_>);
    fn read(row: &mut RowRead<'a, '_>) -> Result<Self, String>;
}

impl<'a> Row<'a> for StepRow<'a> {
    const TABLE: Table = Table::Steps;
    fn payload(&self) -> (Option<Value<'_>>, Option<Action<'_>>) {
        (Some(self.observation), Some(self.action))
    }
    fn push(&self, o: &mut RowPush<'_>) {
        o.u64(self.index);
        o.u64(self.episode_index);
        o.u32(self.frame_index);
        o.u16(self.task_index);
        o.u16(self.task_position);
        o.str(self.task_name);
        o.u64(self.task_step);
        o.str(self.phase.as_str());
        o.str(self.learner.as_str());
        o.u64(self.seed);
        o.value(self.observation);
        o.action(self.action);
        o.f32(self.reward);
        o.bool(Some(self.terminated));
        o.bool(Some(self.truncated));
    }
    fn read(r: &mut RowRead<'a, '_>) -> Result<Self, String> {
        Ok(StepRow {
            index: r.u64()?,
            episode_index: r.u64()?,
            frame_index: r.u32()?,
            task_index: r.u16()?,
            task_position: r.u16()?,
            task_name: r.str()?,
            task_step: r.u64()?,
            phase: r.label(Phase::parse)?,
            learner: r.label(Learner::parse)?,
            seed: r.u64()?,
            observation: r.value()?,
            action: r.action()?,
            reward: r.f32()?,
            terminated: r.bool()?,
            truncated: r.bool()?,
        })
    }
}

impl<'a> Row<'a> for EpisodeRow<'a> {
    const TABLE: Table = Table::Episodes;
    fn payload(&self) -> (Option<Value<'_>>, Option<Action<'_>>) {
        (Some(self.final_observation), None)
    }
    fn push(&self, o: &mut RowPush<'_>) {
        o.u64(self.episode_index);
        o.u16(self.task_index);
        o.u16(self.task_position);
        o.str(self.task_name);
        o.str(self.phase.as_str());
        o.str(self.learner.as_str());
        o.u64(self.seed);
        o.opt_u64(self.reset_seed);
        o.u64(self.start_index);
        o.u32(self.length);
        o.f64(self.episode_return);
        o.bool(self.success);
        o.bool(Some(self.terminated));
        o.bool(Some(self.truncated));
        o.value(self.final_observation);
    }
    fn read(r: &mut RowRead<'a, '_>) -> Result<Self, String> {
        Ok(EpisodeRow {
            episode_index: r.u64()?,
            task_index: r.u16()?,
            task_position: r.u16()?,
            task_name: r.str()?,
            phase: r.label(Phase::parse)?,
            learner: r.label(Learner::parse)?,
            seed: r.u64()?,
            reset_seed: r.opt_u64()?,
            start_index: r.u64()?,
            length: r.u32()?,
            episode_return: r.f64()?,
            success: r.opt_bool()?,
            terminated: r.bool()?,
            truncated: r.bool()?,
            final_observation: r.value()?,
        })
    }
}

impl<'a> Row<'a> for EvalRow<'a> {
    const TABLE: Table = Table::Evals;
    fn payload(&self) -> (Option<Value<'_>>, Option<Action<'_>>) {
        (None, None)
    }
    fn push(&self, o: &mut RowPush<'_>) {
        o.str(self.checkpoint_role.as_str());
        o.u16(self.checkpoint_task_position);
        o.u16(self.eval_task_position);
        o.u16(self.eval_task_index);
        o.str(self.eval_task_name);
        o.u32(self.episode);
        o.str(self.mode.as_str());
        o.u64(self.seed);
        o.f64(self.episode_return);
        o.u32(self.length);
        o.bool(self.success);
        o.opt_u64(self.checkpoint_step);
    }
    fn read(r: &mut RowRead<'a, '_>) -> Result<Self, String> {
        Ok(EvalRow {
            checkpoint_role: r.label(Learner::parse)?,
            checkpoint_task_position: r.u16()?,
            eval_task_position: r.u16()?,
            eval_task_index: r.u16()?,
            eval_task_name: r.str()?,
            episode: r.u32()?,
            mode: r.label(EvalMode::parse)?,
            seed: r.u64()?,
            episode_return: r.f64()?,
            length: r.u32()?,
            success: r.opt_bool()?,
            checkpoint_step: r.opt_u64()?,
        })
    }
}

impl<'a> Row<'a> for MetaRow<'a> {
    const TABLE: Table = Table::MetaBuffer;
    fn payload(&self) -> (Option<Value<'_>>, Option<Action<'_>>) {
        (Some(self.observation), Some(self.action))
    }
    fn push(&self, o: &mut RowPush<'_>) {
        o.u16(self.after_task);
        o.u16(self.source_task_position);
        o.u16(self.source_task_index);
        o.u64(self.source_index);
        o.value(self.observation);
        o.action(self.action);
    }
    fn read(r: &mut RowRead<'a, '_>) -> Result<Self, String> {
        Ok(MetaRow {
            after_task: r.u16()?,
            source_task_position: r.u16()?,
            source_task_index: r.u16()?,
            source_index: r.u64()?,
            observation: r.value()?,
            action: r.action()?,
        })
    }
}

/// A growable column of one table column.
enum ColumnBuffer {
    U16(UInt16Builder),
    U32(UInt32Builder),
    U64(UInt64Builder),
    F32(Float32Builder),
    F64(Float64Builder),
    Bool(BooleanBuilder),
    Utf8(StringBuilder),
    Discrete(Int64Builder),
    Bytes { width: usize, data: Vec<u8> },
    Floats { width: usize, data: Vec<f32> },
}

impl ColumnBuffer {
    fn new(kind: ColumnKind, spaces: &Spaces, capacity: usize) -> Self {
        const RESERVE_BYTES: usize = 256 << 20;
        let value = |storage: ValueStorage| match storage {
            ValueStorage::Discrete => ColumnBuffer::Discrete(Int64Builder::with_capacity(capacity)),
            // Reserved up front only up to a budget (the buffer still grows past it): a wide space read
            // from a file must not size a huge allocation before any row arrives.
            ValueStorage::Bytes(width) => {
                ColumnBuffer::Bytes { width, data: Vec::with_capacity(capacity.min(RESERVE_BYTES / width.max(1)) * width) }
            }
            ValueStorage::Floats(width) => {
                ColumnBuffer::Floats { width, data: Vec::with_capacity(capacity.min(RESERVE_BYTES / (4 * width.max(1))) * width) }
            }
        };
        match kind {
            ColumnKind::U16 => ColumnBuffer::U16(UInt16Builder::with_capacity(capacity)),
            ColumnKind::U32 => ColumnBuffer::U32(UInt32Builder::with_capacity(capacity)),
            ColumnKind::U64 => ColumnBuffer::U64(UInt64Builder::with_capacity(capacity)),
            ColumnKind::F32 => ColumnBuffer::F32(Float32Builder::with_capacity(capacity)),
            ColumnKind::F64 => ColumnBuffer::F64(Float64Builder::with_capacity(capacity)),
            ColumnKind::Bool => ColumnBuffer::Bool(BooleanBuilder::with_capacity(capacity)),
            ColumnKind::Utf8 => ColumnBuffer::Utf8(StringBuilder::with_capacity(capacity, capacity * 16)),
            ColumnKind::Observation => value(spaces.observation.storage()),
            ColumnKind::Action => value(spaces.action.storage()),
        }
    }

    fn finish(&mut self, field: &Field) -> ArrayRef {
        match self {
            ColumnBuffer::U16(b) => Arc::new(b.finish()),
            ColumnBuffer::U32(b) => Arc::new(b.finish()),
            ColumnBuffer::U64(b) => Arc::new(b.finish()),
            ColumnBuffer::F32(b) => Arc::new(b.finish()),
            ColumnBuffer::F64(b) => Arc::new(b.finish()),
            ColumnBuffer::Bool(b) => Arc::new(b.finish()),
            ColumnBuffer::Utf8(b) => Arc::new(b.finish()),
            ColumnBuffer::Discrete(b) => Arc::new(b.finish()),
            ColumnBuffer::Bytes { width, data } => {
                let data = Buffer::from_vec(std::mem::replace(data, Vec::with_capacity(data.capacity())));
                Arc::new(FixedSizeBinaryArray::new(*width as i32, data, None))
            }
            ColumnBuffer::Floats { width, data } => {
                let DataType::FixedSizeList(item, _) = field.data_type() else {
                    unreachable!("float values are stored as fixed-size lists")
                };
                let values = std::mem::replace(data, Vec::with_capacity(data.capacity()));
                Arc::new(FixedSizeListArray::new(
                    item.clone(),
                    *width as i32,
                    Arc::new(Float32Array::from(values)),
                    None,
                ))
            }
        }
    }
}

/// Rows of one table collected column by column, finished into record batches.
pub struct RowBuffer {
    table: Table,
    observation: ValueStorage,
    action: ValueStorage,
    schema: SchemaRef,
    columns: Vec<ColumnBuffer>,
    rows: usize,
}

impl RowBuffer {
    pub fn new(table: Table, spaces: &Spaces, capacity: usize) -> Self {
        let columns = table.columns().iter().map(|c| ColumnBuffer::new(c.kind, spaces, capacity)).collect();
        RowBuffer {
            table,
            observation: spaces.observation.storage(),
            action: spaces.action.storage(),
            schema: table.schema(spaces),
            columns,
            rows: 0,
        }
    }

    pub fn table(&self) -> Table {
        self.table
    }

    pub fn schema(&self) -> &SchemaRef {
        &self.schema
    }

    pub fn len(&self) -> usize {
        self.rows
    }

    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// Appends a row. A row that does not fit (an observation of the wrong width) is refused whole: the
    /// buffer is left as it was.
    pub fn push<'a, R: Row<'a>>(&mut self, row: &R) -> Result<()> {
        assert_eq!(R::TABLE, self.table, "a {:?} row pushed into a {:?} buffer", R::TABLE, self.table);
        let (observation, action) = row.payload();
        let refuse = |what: &str, storage: ValueStorage, got: String| StorageError::Row {
            table: self.table.name().into(),
            detail: format!("the {what} space is stored as {}, got {got}", describe(storage)),
        };
        if let Some(v) = observation {
            let fits = matches!((self.observation, v),
                (ValueStorage::Bytes(w), Value::Bytes(b)) if b.len() == w)
                || matches!((self.observation, v), (ValueStorage::Floats(w), Value::Floats(f)) if f.len() == w);
            if !fits {
                return Err(refuse("observation", self.observation, describe_value(&v)));
            }
        }
        if let Some(a) = action {
            let fits = match (self.action, a) {
                (ValueStorage::Discrete, Action::Discrete(_)) => true,
                (ValueStorage::Floats(w), Action::Continuous(f)) => f.len() == w,
                _ => false,
            };
            if !fits {
                let got = match a {
                    Action::Discrete(v) => format!("the discrete action {v}"),
                    Action::Continuous(f) => format!("a continuous action of {} floats", f.len()),
                };
                return Err(refuse("action", self.action, got));
            }
        }
        row.push(&mut RowPush { columns: &mut self.columns, next: 0 });
        self.rows += 1;
        Ok(())
    }

    /// Takes the buffered rows out as one record batch; the buffer is empty afterwards.
    pub fn finish(&mut self) -> RecordBatch {
        let arrays: Vec<ArrayRef> =
            self.columns.iter_mut().zip(self.schema.fields()).map(|(c, f)| c.finish(f)).collect();
        self.rows = 0;
        RecordBatch::try_new(self.schema.clone(), arrays).expect("buffers match the schema")
    }
}

/// Writes the values of one row into the column buffers, in column order.
pub struct RowPush<'b> {
    columns: &'b mut [ColumnBuffer],
    next: usize,
}

impl RowPush<'_> {
    fn column(&mut self) -> &mut ColumnBuffer {
        let c = &mut self.columns[self.next];
        self.next += 1;
        c
    }

    fn u16(&mut self, v: u16) {
        let ColumnBuffer::U16(b) = self.column() else { unreachable!() };
        b.append_value(v)
    }
    fn u32(&mut self, v: u32) {
        let ColumnBuffer::U32(b) = self.column() else { unreachable!() };
        b.append_value(v)
    }
    fn u64(&mut self, v: u64) {
        let ColumnBuffer::U64(b) = self.column() else { unreachable!() };
        b.append_value(v)
    }
    fn opt_u64(&mut self, v: Option<u64>) {
        let ColumnBuffer::U64(b) = self.column() else { unreachable!() };
        b.append_option(v)
    }
    fn f32(&mut self, v: f32) {
        let ColumnBuffer::F32(b) = self.column() else { unreachable!() };
        b.append_value(v)
    }
    fn f64(&mut self, v: f64) {
        let ColumnBuffer::F64(b) = self.column() else { unreachable!() };
        b.append_value(v)
    }
    fn bool(&mut self, v: Option<bool>) {
        let ColumnBuffer::Bool(b) = self.column() else { unreachable!() };
        b.append_option(v)
    }
    fn str(&mut self, v: &str) {
        let ColumnBuffer::Utf8(b) = self.column() else { unreachable!() };
        b.append_value(v)
    }
    fn value(&mut self, v: Value<'_>) {
        match (self.column(), v) {
            (ColumnBuffer::Bytes { data, .. }, Value::Bytes(b)) => data.extend_from_slice(b),
            (ColumnBuffer::Floats { data, .. }, Value::Floats(f)) => data.extend_from_slice(f),
            _ => unreachable!("values are checked against the spaces before a row is pushed"),
        }
    }
    fn action(&mut self, a: Action<'_>) {
        match a {
            Action::Continuous(f) => self.value(Value::Floats(f)),
            Action::Discrete(v) => {
                let ColumnBuffer::Discrete(b) = self.column() else { unreachable!() };
                b.append_value(v)
            }
        }
    }
}

fn describe(storage: ValueStorage) -> String {
    match storage {
        ValueStorage::Bytes(width) => format!("{width} bytes per row"),
        ValueStorage::Floats(width) => format!("{width} floats per row"),
        ValueStorage::Discrete => "one discrete value per row".into(),
    }
}

fn describe_value(v: &Value<'_>) -> String {
    match v {
        Value::Bytes(b) => format!("{} bytes", b.len()),
        Value::Floats(f) => format!("{} floats", f.len()),
    }
}

/// A typed, downcast view of one column of a record batch.
enum ColumnView<'a> {
    U16(&'a PrimitiveArray<UInt16Type>),
    U32(&'a PrimitiveArray<UInt32Type>),
    U64(&'a PrimitiveArray<UInt64Type>),
    F32(&'a PrimitiveArray<Float32Type>),
    F64(&'a PrimitiveArray<Float64Type>),
    Bool(&'a BooleanArray),
    Utf8(&'a StringArray),
    Discrete(&'a PrimitiveArray<Int64Type>),
    Bytes(&'a FixedSizeBinaryArray),
    Floats { list: &'a FixedSizeListArray, values: &'a [f32] },
}

/// The rows of a record batch of one table, read without copying.
pub struct BatchRows<'a> {
    table: Table,
    columns: Vec<ColumnView<'a>>,
    len: usize,
}

impl<'a> BatchRows<'a> {
    /// Views a batch whose schema is the table's (checked, with the error naming the column).
    pub fn new(table: Table, batch: &'a RecordBatch) -> Result<Self, String> {
        let spaces = crate::schema::check_schema(table, batch.schema_ref())?;
        let columns = table
            .columns()
            .iter()
            .zip(batch.columns())
            .map(|(c, a)| {
                Ok(match c.kind {
                    ColumnKind::U16 => ColumnView::U16(a.as_primitive()),
                    ColumnKind::U32 => ColumnView::U32(a.as_primitive()),
                    ColumnKind::U64 => ColumnView::U64(a.as_primitive()),
                    ColumnKind::F32 => ColumnView::F32(a.as_primitive()),
                    ColumnKind::F64 => ColumnView::F64(a.as_primitive()),
                    ColumnKind::Bool => ColumnView::Bool(a.as_boolean()),
                    ColumnKind::Utf8 => ColumnView::Utf8(a.as_string()),
                    ColumnKind::Observation | ColumnKind::Action => {
                        let space = if c.kind == ColumnKind::Observation { &spaces.observation } else { &spaces.action };
                        match space.storage() {
                            ValueStorage::Discrete => ColumnView::Discrete(a.as_primitive()),
                            ValueStorage::Bytes(_) => ColumnView::Bytes(a.as_fixed_size_binary()),
                            ValueStorage::Floats(_) => {
                                let list = a.as_fixed_size_list();
                                let values = list.values().as_primitive::<Float32Type>().values();
                                ColumnView::Floats { list, values }
                            }
                        }
                    }
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        Ok(BatchRows { table, columns, len: batch.num_rows() })
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Row `i` of the batch.
    pub fn get<R: Row<'a>>(&self, i: usize) -> Result<R, String> {
        assert_eq!(R::TABLE, self.table, "reading {:?} rows from a {:?} batch", R::TABLE, self.table);
        R::read(&mut RowRead { columns: &self.columns, row: i, next: 0, table: self.table })
    }

    /// All rows, in order.
    pub fn iter<R: Row<'a>>(&self) -> impl Iterator<Item = Result<R, String>> + use<'_, 'a, R> {
        (0..self.len).map(|i| self.get(i))
    }
}

/// Reads the values of one row, in column order.
pub struct RowRead<'a, 'b> {
    columns: &'b [ColumnView<'a>],
    row: usize,
    next: usize,
    table: Table,
}

fn non_null(name: &str, a: &dyn Array, row: usize) -> Result<(), String> {
    if a.is_null(row) {
        Err(format!("column `{name}` is null in row {row}"))
    } else {
        Ok(())
    }
}

macro_rules! scalar {
    ($fn:ident, $opt:ident, $variant:ident, $ty:ty) => {
        fn $fn(&mut self) -> Result<$ty, String> {
            let (name, row) = (self.name(), self.row);
            let ColumnView::$variant(a) = self.column() else { unreachable!() };
            non_null(name, *a, row)?;
            Ok(a.value(row))
        }
        #[allow(dead_code)]
        fn $opt(&mut self) -> Result<Option<$ty>, String> {
            let row = self.row;
            let ColumnView::$variant(a) = self.column() else { unreachable!() };
            Ok(a.is_valid(row).then(|| a.value(row)))
        }
    };
}

impl<'a, 'b> RowRead<'a, 'b> {
    fn name(&self) -> &'static str {
        self.table.columns()[self.next].name
    }

    fn column(&mut self) -> &'b ColumnView<'a> {
        let columns = self.columns;
        self.next += 1;
        &columns[self.next - 1]
    }

    scalar!(u16, opt_u16, U16, u16);
    scalar!(u32, opt_u32, U32, u32);
    scalar!(u64, opt_u64, U64, u64);
    scalar!(f32, opt_f32, F32, f32);
    scalar!(f64, opt_f64, F64, f64);
    scalar!(bool, opt_bool, Bool, bool);

    fn str(&mut self) -> Result<&'a str, String> {
        let (name, row) = (self.name(), self.row);
        let ColumnView::Utf8(a) = self.column() else { unreachable!() };
        non_null(name, *a, row)?;
        Ok(a.value(row))
    }

    fn label<T>(&mut self, parse: fn(&str) -> Option<T>) -> Result<T, String> {
        let name = self.name();
        let s = self.str()?;
        parse(s).ok_or_else(|| format!("column `{name}`: unknown value `{s}` in row {}", self.row))
    }

    fn value(&mut self) -> Result<Value<'a>, String> {
        let (name, row) = (self.name(), self.row);
        match self.column() {
            ColumnView::Bytes(a) => {
                non_null(name, *a, row)?;
                Ok(Value::Bytes(a.value(row)))
            }
            ColumnView::Floats { list, values } => {
                non_null(name, *list, row)?;
                Ok(Value::Floats(float_row(list, values, row)))
            }
            // A space whose storage is neither (a file made elsewhere): an error, not a panic.
            _ => Err(format!("column `{name}`: observations are stored as bytes or floats, not this column's type")),
        }
    }

    fn action(&mut self) -> Result<Action<'a>, String> {
        let (name, row) = (self.name(), self.row);
        match self.column() {
            ColumnView::Discrete(a) => {
                non_null(name, *a, row)?;
                Ok(Action::Discrete(a.value(row)))
            }
            ColumnView::Floats { list, values } => {
                non_null(name, *list, row)?;
                Ok(Action::Continuous(float_row(list, values, row)))
            }
            _ => Err("byte-valued actions are not supported".into()),
        }
    }
}

/// The floats of row `i` of a fixed-size list column.
fn float_row<'a>(list: &FixedSizeListArray, values: &'a [f32], i: usize) -> &'a [f32] {
    let width = list.value_length() as usize;
    let start = list.value_offset_at(i);
    &values[start..start + width]
}

/// Any column's value in one row, for code that handles every table alike (the MCAP codec).
#[derive(Clone, Debug, PartialEq)]
pub enum FieldValue<'a> {
    U16(u16),
    U32(u32),
    U64(Option<u64>),
    F32(f32),
    F64(f64),
    Bool(Option<bool>),
    Str(std::borrow::Cow<'a, str>),
    Discrete(i64),
    Bytes(std::borrow::Cow<'a, [u8]>),
    Floats(std::borrow::Cow<'a, [f32]>),
}

impl RowBuffer {
    /// Appends a row given as one value per column, in column order. Values of the wrong kind or width are
    /// refused before anything is appended.
    pub fn push_fields(&mut self, fields: &[FieldValue<'_>]) -> Result<()> {
        let refuse = |detail: String| StorageError::Row { table: self.table.name().into(), detail };
        if fields.len() != self.columns.len() {
            return Err(refuse(format!("{} values for {} columns", fields.len(), self.columns.len())));
        }
        for ((column, buffer), value) in self.table.columns().iter().zip(&self.columns).zip(fields) {
            let fits = match (buffer, value) {
                (ColumnBuffer::U16(_), FieldValue::U16(_))
                | (ColumnBuffer::U32(_), FieldValue::U32(_))
                | (ColumnBuffer::F32(_), FieldValue::F32(_))
                | (ColumnBuffer::F64(_), FieldValue::F64(_))
                | (ColumnBuffer::Utf8(_), FieldValue::Str(_))
                | (ColumnBuffer::Discrete(_), FieldValue::Discrete(_)) => true,
                (ColumnBuffer::U64(_), FieldValue::U64(v)) => column.nullable || v.is_some(),
                (ColumnBuffer::Bool(_), FieldValue::Bool(v)) => column.nullable || v.is_some(),
                (ColumnBuffer::Bytes { width, .. }, FieldValue::Bytes(b)) => b.len() == *width,
                (ColumnBuffer::Floats { width, .. }, FieldValue::Floats(f)) => f.len() == *width,
                _ => false,
            };
            if !fits {
                return Err(refuse(format!("column `{}` cannot hold {value:?}", column.name)));
            }
        }
        for (buffer, value) in self.columns.iter_mut().zip(fields) {
            match (buffer, value) {
                (ColumnBuffer::U16(b), FieldValue::U16(v)) => b.append_value(*v),
                (ColumnBuffer::U32(b), FieldValue::U32(v)) => b.append_value(*v),
                (ColumnBuffer::U64(b), FieldValue::U64(v)) => b.append_option(*v),
                (ColumnBuffer::F32(b), FieldValue::F32(v)) => b.append_value(*v),
                (ColumnBuffer::F64(b), FieldValue::F64(v)) => b.append_value(*v),
                (ColumnBuffer::Bool(b), FieldValue::Bool(v)) => b.append_option(*v),
                (ColumnBuffer::Utf8(b), FieldValue::Str(v)) => b.append_value(v),
                (ColumnBuffer::Discrete(b), FieldValue::Discrete(v)) => b.append_value(*v),
                (ColumnBuffer::Bytes { data, .. }, FieldValue::Bytes(v)) => data.extend_from_slice(v),
                (ColumnBuffer::Floats { data, .. }, FieldValue::Floats(v)) => data.extend_from_slice(v),
                _ => unreachable!("checked above"),
            }
        }
        self.rows += 1;
        Ok(())
    }
}

impl<'a> BatchRows<'a> {
    /// Row `i` as one value per column, in column order.
    pub fn fields(&self, i: usize) -> Vec<FieldValue<'a>> {
        use std::borrow::Cow;
        self.columns
            .iter()
            .map(|c| match c {
                ColumnView::U16(a) => FieldValue::U16(a.value(i)),
                ColumnView::U32(a) => FieldValue::U32(a.value(i)),
                ColumnView::U64(a) => FieldValue::U64(a.is_valid(i).then(|| a.value(i))),
                ColumnView::F32(a) => FieldValue::F32(a.value(i)),
                ColumnView::F64(a) => FieldValue::F64(a.value(i)),
                ColumnView::Bool(a) => FieldValue::Bool(a.is_valid(i).then(|| a.value(i))),
                ColumnView::Utf8(a) => FieldValue::Str(Cow::Borrowed(a.value(i))),
                ColumnView::Discrete(a) => FieldValue::Discrete(a.value(i)),
                ColumnView::Bytes(a) => FieldValue::Bytes(Cow::Borrowed(a.value(i))),
                ColumnView::Floats { list, values } => FieldValue::Floats(Cow::Borrowed(float_row(list, values, i))),
            })
            .collect()
    }
}
