//! Scenario keys written as text: a dotted key (`guidance.delta`, `faults[0].probability`)
//! and a scalar value, set into a scenario document before it is parsed. Sweeps vary
//! scenarios this way, and an FMU's parameters are set so.

use toml_edit::{DocumentMut, Item};

/// A parameter value of a run, as written in the scenario.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Int(i64),
    Float(f64),
    Str(String),
    Bool(bool),
}

impl Value {
    /// A TOML scalar as a value (none for an array or a table).
    pub fn from_toml(v: &toml::Value) -> Option<Value> {
        Some(match v {
            toml::Value::Integer(i) => Value::Int(*i),
            toml::Value::Float(f) => Value::Float(*f),
            toml::Value::String(s) => Value::Str(s.clone()),
            toml::Value::Boolean(b) => Value::Bool(*b),
            _ => return None,
        })
    }

    /// As a number (for the figures' axes and the polar current).
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Int(i) => Some(*i as f64),
            Value::Float(f) => Some(*f),
            _ => None,
        }
    }

    fn to_edit(&self) -> toml_edit::Value {
        match self {
            Value::Int(i) => (*i).into(),
            Value::Float(f) => (*f).into(),
            Value::Str(s) => s.as_str().into(),
            Value::Bool(b) => (*b).into(),
        }
    }
}

impl std::fmt::Display for Value {
    /// Floats in their shortest form that reads back to the same number.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Value::Int(i) => write!(f, "{i}"),
            Value::Float(x) => write!(f, "{x}"),
            Value::Str(s) => write!(f, "{s}"),
            Value::Bool(b) => write!(f, "{b}"),
        }
    }
}

/// Set a dotted key (`a.b`, `faults[0].p`) in a scenario document. A number written where
/// the base has an integer must be whole; a float where the base has a float is kept so.
pub fn set_key(doc: &mut DocumentMut, key: &str, value: &Value) -> Result<(), String> {
    let mut parts: Vec<(String, Option<usize>)> = Vec::new();
    for seg in key.split('.') {
        let (name, index) = match seg.split_once('[') {
            Some((n, rest)) => {
                let i = rest
                    .strip_suffix(']')
                    .and_then(|r| r.parse::<usize>().ok())
                    .ok_or_else(|| format!("`{key}`: `{seg}` is not name[index]"))?;
                (n, Some(i))
            }
            None => (seg, None),
        };
        if name.is_empty() {
            return Err(format!("`{key}`: an empty part"));
        }
        parts.push((name.to_string(), index));
    }
    set_in(doc.as_table_mut(), key, &parts, value)
}

/// [`set_key`] from one table (the document's, a sub-table's or a `[[…]]` entry's) down the
/// rest of the key's parts.
fn set_in(
    table: &mut dyn toml_edit::TableLike,
    key: &str,
    parts: &[(String, Option<usize>)],
    value: &Value,
) -> Result<(), String> {
    let Some(((name, index), rest)) = parts.split_first() else {
        return Err(format!("`{key}`: an empty key"));
    };
    if rest.is_empty() && index.is_none() {
        let old = table.get(name);
        let v = match (old.and_then(|o| o.as_value()), value) {
            (Some(toml_edit::Value::Integer(_)), Value::Float(f)) => {
                if f.fract() != 0.0 {
                    return Err(format!(
                        "`{key}` = {f}: the scenario has a whole number there"
                    ));
                }
                toml_edit::Value::from(*f as i64)
            }
            (Some(toml_edit::Value::Float(_)), Value::Int(i)) => toml_edit::Value::from(*i as f64),
            _ => value.to_edit(),
        };
        table.insert(name, Item::Value(v));
        return Ok(());
    }
    if !table.contains_key(name) {
        if index.is_some() {
            return Err(format!(
                "`{key}`: the base scenario has no `{name}` entries (add them there, then sweep their keys)"
            ));
        }
        table.insert(name, Item::Table(toml_edit::Table::new()));
    }
    let Some(next) = table.get_mut(name) else {
        return Err(format!("`{key}`: no `{name}`"));
    };
    let inner: &mut dyn toml_edit::TableLike = match (index, next) {
        (None, next) => next
            .as_table_like_mut()
            .ok_or_else(|| format!("`{key}`: `{name}` is a value, not a table"))?,
        (Some(i), Item::ArrayOfTables(a)) if *i < a.len() => {
            if rest.is_empty() {
                return Err(format!(
                    "`{key}`: name a key of the entry, e.g. {key}.probability"
                ));
            }
            a.get_mut(*i)
                .ok_or_else(|| format!("`{key}`: no entry {i}"))?
        }
        (Some(i), next) => {
            let len = next.as_array_of_tables().map_or(0, |a| a.len());
            return Err(format!(
                "`{key}`: the base scenario has {len} `[[{name}]]` entries (index {i} is past them)"
            ));
        }
    };
    set_in(inner, key, rest, value)
}
