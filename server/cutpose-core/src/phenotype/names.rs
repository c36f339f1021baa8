//! File names of a row-scanning robot: capture time, camera and odometer, by a pattern.
//!
//! Seed 002 (§2.2) says only that "the date and time of image capture, camera position, and
//! distance covered read from the odometer are encoded in the image filenames"; it gives no
//! concrete layout. Our default, [`DEFAULT_PATTERN`], is `{time}_cam{camera}_odo{odometer}`,
//! e.g. `20190626T221530_cam1_odo012400` (odometer in millimetres, camera 0 the lowest).
//! Any other layout is a pattern of literal text and the fields `{time}`, `{camera}`,
//! `{odometer}` and `{skip}` (any text, ignored), matched against the file stem.

use std::fmt;

/// The default file-name pattern (our convention; the seed states none).
pub const DEFAULT_PATTERN: &str = "{time}_cam{camera}_odo{odometer}";

/// A field of a pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Field {
    Time,
    Camera,
    Odometer,
    Skip,
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Token {
    Literal(String),
    Field(Field),
}

/// Why a pattern was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PatternError {
    /// `{name}` is not a known field.
    #[error("unknown field {{{0}}} in file-name pattern (known: time, camera, odometer, skip)")]
    UnknownField(String),
    /// A `{` without its `}`.
    #[error("unclosed '{{' in file-name pattern")]
    Unclosed,
    /// Two fields with no literal text between them cannot be told apart.
    #[error("fields {{{0}}} and {{{1}}} need literal text between them")]
    Adjacent(String, String),
    /// Camera and odometer are required.
    #[error("file-name pattern must contain {{camera}} and {{odometer}}")]
    Missing,
    /// A field appears twice.
    #[error("field {{{0}}} appears twice")]
    Repeated(String),
}

/// A parsed file-name pattern.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileNamePattern {
    tokens: Vec<Token>,
    text: String,
}

/// What a file name says.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageName {
    /// Capture time as written (empty when the pattern has no `{time}`).
    pub time: String,
    /// Camera index (0 = the lowest camera).
    pub camera: u32,
    /// Distance along the row read from the odometer, millimetres.
    pub odometer_mm: f64,
}

impl fmt::Display for FileNamePattern {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.text)
    }
}

impl Field {
    fn name(self) -> &'static str {
        match self {
            Field::Time => "time",
            Field::Camera => "camera",
            Field::Odometer => "odometer",
            Field::Skip => "skip",
        }
    }
}

impl Default for FileNamePattern {
    fn default() -> Self {
        Self::parse(DEFAULT_PATTERN).unwrap_or_else(|_| unreachable!("the default pattern parses"))
    }
}

impl FileNamePattern {
    /// Parses a pattern such as [`DEFAULT_PATTERN`].
    pub fn parse(text: &str) -> Result<Self, PatternError> {
        let mut tokens = Vec::new();
        let mut rest = text;
        while !rest.is_empty() {
            if let Some(open) = rest.find('{') {
                if open > 0 {
                    tokens.push(Token::Literal(rest[..open].to_string()));
                }
                let close = rest[open..].find('}').ok_or(PatternError::Unclosed)? + open;
                let field = match &rest[open + 1..close] {
                    "time" => Field::Time,
                    "camera" => Field::Camera,
                    "odometer" => Field::Odometer,
                    "skip" => Field::Skip,
                    other => return Err(PatternError::UnknownField(other.to_string())),
                };
                if let Some(Token::Field(prev)) = tokens.last() {
                    return Err(PatternError::Adjacent(prev.name().into(), field.name().into()));
                }
                if field != Field::Skip && tokens.contains(&Token::Field(field)) {
                    return Err(PatternError::Repeated(field.name().into()));
                }
                tokens.push(Token::Field(field));
                rest = &rest[close + 1..];
            } else {
                tokens.push(Token::Literal(rest.to_string()));
                rest = "";
            }
        }
        let has = |f| tokens.contains(&Token::Field(f));
        if !has(Field::Camera) || !has(Field::Odometer) {
            return Err(PatternError::Missing);
        }
        Ok(Self { tokens, text: text.to_string() })
    }

    /// Reads a file stem (the name without extension); `None` when it does not match.
    ///
    /// A field's text runs to the first occurrence of the literal after it (or to the end).
    pub fn read(&self, stem: &str) -> Option<ImageName> {
        let mut rest = stem;
        let (mut time, mut camera, mut odometer) = (String::new(), None, None);
        let mut i = 0;
        while i < self.tokens.len() {
            match &self.tokens[i] {
                Token::Literal(l) => rest = rest.strip_prefix(l.as_str())?,
                Token::Field(field) => {
                    let end = match self.tokens.get(i + 1) {
                        Some(Token::Literal(next)) => rest.find(next.as_str())?,
                        _ => rest.len(),
                    };
                    let value = &rest[..end];
                    if value.is_empty() {
                        return None;
                    }
                    match field {
                        Field::Time => time = value.to_string(),
                        Field::Camera => camera = Some(value.parse::<u32>().ok()?),
                        Field::Odometer => {
                            odometer = Some(value.parse::<f64>().ok().filter(|v| v.is_finite())?)
                        }
                        Field::Skip => {}
                    }
                    rest = &rest[end..];
                }
            }
            i += 1;
        }
        if !rest.is_empty() {
            return None;
        }
        Some(ImageName { time, camera: camera?, odometer_mm: odometer? })
    }

    /// The stem this pattern reads back as `name` (used by generators and tests).
    pub fn format(&self, name: &ImageName) -> String {
        self.tokens
            .iter()
            .map(|t| match t {
                Token::Literal(l) => l.clone(),
                Token::Field(Field::Time) => name.time.clone(),
                Token::Field(Field::Camera) => name.camera.to_string(),
                Token::Field(Field::Odometer) => format!("{:06.0}", name.odometer_mm),
                Token::Field(Field::Skip) => "x".to_string(),
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_pattern_reads_time_camera_and_odometer() {
        let p = FileNamePattern::default();
        let n = p.read("20190626T221530_cam2_odo012400").expect("matches");
        assert_eq!(n.time, "20190626T221530");
        assert_eq!(n.camera, 2);
        assert_eq!(n.odometer_mm, 12400.0);
        assert_eq!(p.format(&n), "20190626T221530_cam2_odo012400");
    }

    #[test]
    fn non_matching_names_are_none() {
        let p = FileNamePattern::default();
        assert!(p.read("20190626_cam2_odo012400_depth").is_none());
        assert!(p.read("20190626_camX_odo012400").is_none());
        assert!(p.read("snapshot").is_none());
    }

    #[test]
    fn custom_pattern_with_skip_and_decimals() {
        let p = FileNamePattern::parse("row{skip}-{odometer}-c{camera}").expect("parses");
        let n = p.read("row07-1234.5-c0").expect("matches");
        assert_eq!((n.camera, n.odometer_mm, n.time.as_str()), (0, 1234.5, ""));
    }

    #[test]
    fn bad_patterns_are_refused() {
        assert_eq!(
            FileNamePattern::parse("{camera}{odometer}"),
            Err(PatternError::Adjacent("camera".into(), "odometer".into()))
        );
        assert_eq!(FileNamePattern::parse("{cam}_{odometer}"), Err(PatternError::UnknownField("cam".into())));
        assert_eq!(FileNamePattern::parse("{time}_{odometer}"), Err(PatternError::Missing));
        assert_eq!(
            FileNamePattern::parse("{camera_{odometer}"),
            Err(PatternError::UnknownField("camera_{odometer".into()))
        );
        assert_eq!(FileNamePattern::parse("{camera}_{odometer"), Err(PatternError::Unclosed));
    }
}
