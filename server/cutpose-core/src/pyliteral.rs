//! A parser for the Python literals Ultralytics stores in ONNX `metadata_props`
//! (`"{0: 'tomato'}"`, `"[640, 640]"`, `"{'nms': None, 'half': False}"`).
//!
//! Hand-written because no crate parses Python literals, and JSON parsers refuse single
//! quotes, `True`/`None` and integer dict keys.

use std::collections::BTreeMap;

/// A parsed Python literal.
#[derive(Debug, Clone, PartialEq)]
pub enum PyValue {
    /// `None`
    None,
    /// `True` / `False`
    Bool(bool),
    /// An integer.
    Int(i64),
    /// A float.
    Float(f64),
    /// A string (either quote style).
    Str(String),
    /// A list or tuple.
    List(Vec<PyValue>),
    /// A dict, keys kept in order of appearance.
    Dict(Vec<(PyValue, PyValue)>),
}

impl PyValue {
    /// As an integer (floats with no fraction too).
    pub fn as_int(&self) -> Option<i64> {
        match self {
            PyValue::Int(i) => Some(*i),
            PyValue::Float(f) if f.fract() == 0.0 => Some(*f as i64),
            _ => None,
        }
    }

    /// As a string.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            PyValue::Str(s) => Some(s),
            _ => None,
        }
    }

    /// As a bool.
    pub fn as_bool(&self) -> Option<bool> {
        match self {
            PyValue::Bool(b) => Some(*b),
            _ => None,
        }
    }

    /// Looks a string key up in a dict.
    pub fn get(&self, key: &str) -> Option<&PyValue> {
        match self {
            PyValue::Dict(items) => items.iter().find(|(k, _)| k.as_str() == Some(key)).map(|(_, v)| v),
            _ => None,
        }
    }

    /// A `{int: str}` dict as a map (Ultralytics `names`).
    pub fn as_index_names(&self) -> Option<BTreeMap<usize, String>> {
        match self {
            PyValue::Dict(items) => items
                .iter()
                .map(|(k, v)| Some((usize::try_from(k.as_int()?).ok()?, v.as_str()?.to_string())))
                .collect(),
            PyValue::List(items) => {
                items.iter().enumerate().map(|(i, v)| Some((i, v.as_str()?.to_string()))).collect()
            }
            _ => None,
        }
    }

    /// A list of integers.
    pub fn as_int_list(&self) -> Option<Vec<i64>> {
        match self {
            PyValue::List(items) => items.iter().map(PyValue::as_int).collect(),
            _ => None,
        }
    }
}

/// Parses one Python literal; the whole string must be consumed.
pub fn parse(text: &str) -> Result<PyValue, String> {
    let mut p = Parser { chars: text.chars().collect(), pos: 0 };
    let v = p.value()?;
    p.skip_ws();
    if p.pos != p.chars.len() {
        return Err(format!("unexpected '{}' at {} in Python literal", p.chars[p.pos], p.pos));
    }
    Ok(v)
}

struct Parser {
    chars: Vec<char>,
    pos: usize,
}

impl Parser {
    fn skip_ws(&mut self) {
        while self.pos < self.chars.len() && self.chars[self.pos].is_whitespace() {
            self.pos += 1;
        }
    }

    fn peek(&mut self) -> Option<char> {
        self.skip_ws();
        self.chars.get(self.pos).copied()
    }

    fn expect(&mut self, c: char) -> Result<(), String> {
        if self.peek() == Some(c) {
            self.pos += 1;
            Ok(())
        } else {
            Err(format!("expected '{c}' at {} in Python literal", self.pos))
        }
    }

    fn value(&mut self) -> Result<PyValue, String> {
        match self.peek() {
            Some('{') => self.dict(),
            Some('[') => self.seq('[', ']'),
            Some('(') => self.seq('(', ')'),
            Some(q @ ('\'' | '"')) => self.string(q),
            Some(c) if c == '-' || c == '+' || c == '.' || c.is_ascii_digit() => self.number(),
            Some(c) if c.is_alphabetic() => {
                let start = self.pos;
                while self.pos < self.chars.len()
                    && (self.chars[self.pos].is_alphanumeric() || self.chars[self.pos] == '_')
                {
                    self.pos += 1;
                }
                let word: String = self.chars[start..self.pos].iter().collect();
                match word.as_str() {
                    "None" => Ok(PyValue::None),
                    "True" => Ok(PyValue::Bool(true)),
                    "False" => Ok(PyValue::Bool(false)),
                    "inf" => Ok(PyValue::Float(f64::INFINITY)),
                    "nan" => Ok(PyValue::Float(f64::NAN)),
                    other => Err(format!("unknown name '{other}' in Python literal")),
                }
            }
            Some(c) => Err(format!("unexpected '{c}' at {} in Python literal", self.pos)),
            None => Err("unexpected end of Python literal".to_string()),
        }
    }

    fn dict(&mut self) -> Result<PyValue, String> {
        self.expect('{')?;
        let mut items = Vec::new();
        loop {
            if self.peek() == Some('}') {
                self.pos += 1;
                return Ok(PyValue::Dict(items));
            }
            let k = self.value()?;
            self.expect(':')?;
            let v = self.value()?;
            items.push((k, v));
            match self.peek() {
                Some(',') => self.pos += 1,
                Some('}') => {}
                _ => return Err(format!("expected ',' or '}}' at {} in Python literal", self.pos)),
            }
        }
    }

    fn seq(&mut self, open: char, close: char) -> Result<PyValue, String> {
        self.expect(open)?;
        let mut items = Vec::new();
        loop {
            if self.peek() == Some(close) {
                self.pos += 1;
                return Ok(PyValue::List(items));
            }
            items.push(self.value()?);
            match self.peek() {
                Some(',') => self.pos += 1,
                Some(c) if c == close => {}
                _ => return Err(format!("expected ',' or '{close}' at {} in Python literal", self.pos)),
            }
        }
    }

    fn string(&mut self, quote: char) -> Result<PyValue, String> {
        self.pos += 1;
        let mut s = String::new();
        while let Some(&c) = self.chars.get(self.pos) {
            self.pos += 1;
            match c {
                '\\' => {
                    let e = *self.chars.get(self.pos).ok_or("unterminated escape in Python literal")?;
                    self.pos += 1;
                    s.push(match e {
                        'n' => '\n',
                        't' => '\t',
                        'r' => '\r',
                        '0' => '\0',
                        other => other,
                    });
                }
                c if c == quote => return Ok(PyValue::Str(s)),
                c => s.push(c),
            }
        }
        Err("unterminated string in Python literal".to_string())
    }

    fn number(&mut self) -> Result<PyValue, String> {
        let start = self.pos;
        while self.pos < self.chars.len()
            && (self.chars[self.pos].is_ascii_alphanumeric()
                || matches!(self.chars[self.pos], '-' | '+' | '.' | '_'))
        {
            self.pos += 1;
        }
        let text: String = self.chars[start..self.pos].iter().filter(|c| **c != '_').collect();
        if let Ok(i) = text.parse::<i64>() {
            return Ok(PyValue::Int(i));
        }
        text.parse::<f64>().map(PyValue::Float).map_err(|_| format!("bad number '{text}' in Python literal"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_ultralytics_names() {
        let v = parse("{0: 'tomato', 1: 'peduncle'}").expect("parses");
        let names = v.as_index_names().expect("names");
        assert_eq!(names[&0], "tomato");
        assert_eq!(names[&1], "peduncle");
    }

    #[test]
    fn parses_imgsz_and_kpt_shape() {
        assert_eq!(parse("[640, 640]").expect("parses").as_int_list(), Some(vec![640, 640]));
        assert_eq!(parse("[4, 3]").expect("parses").as_int_list(), Some(vec![4, 3]));
        assert_eq!(parse("32").expect("parses").as_int(), Some(32));
    }

    #[test]
    fn parses_args_with_python_constants() {
        let v = parse(
            "{'data': None, 'batch': 1, 'fraction': 1.0, 'quantize': None, 'nms': None, 'dynamic': False, 'simplify': True, 'opset': 17}",
        )
        .expect("parses");
        assert_eq!(v.get("data"), Some(&PyValue::None));
        assert_eq!(v.get("dynamic").and_then(PyValue::as_bool), Some(false));
        assert_eq!(v.get("simplify").and_then(PyValue::as_bool), Some(true));
        assert_eq!(v.get("fraction"), Some(&PyValue::Float(1.0)));
        assert_eq!(v.get("opset").and_then(PyValue::as_int), Some(17));
    }

    #[test]
    fn parses_quotes_escapes_and_tuples() {
        let v = parse(r#"{"it's": 'a \'b\'', 't': (1, 2,)}"#).expect("parses");
        assert_eq!(v.get("it's").and_then(PyValue::as_str), Some("a 'b'"));
        assert_eq!(v.get("t").and_then(PyValue::as_int_list), Some(vec![1, 2]));
    }

    #[test]
    fn refuses_garbage() {
        assert!(parse("{0: 'a'").is_err());
        assert!(parse("[1, 2] x").is_err());
        assert!(parse("import os").is_err());
        assert!(parse("'unterminated").is_err());
    }
}
