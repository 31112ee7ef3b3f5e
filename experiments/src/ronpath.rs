//! Finds where a field path (`robots[2].body.k_left_sqrt_m`) stands in RON source text.
//!
//! serde reports *what* is wrong with a value after deserialisation (a negative noise, a
//! robot inside a wall) but not *where* it was written. This small scanner walks the RON
//! tokens with a stack of open containers so validation errors can name the line and column
//! a user has to fix. It only needs to understand RON's structure (strings, comments,
//! brackets, `field:` pairs, commas), not its values.

/// One step of a field path.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Segment {
    /// A struct field or map key.
    Field(String),
    /// An element of a list or tuple.
    Index(usize),
}

/// Parses `a.b[3].c` into segments. Returns `None` on malformed input.
pub fn parse_path(path: &str) -> Option<Vec<Segment>> {
    let mut out = Vec::new();
    for part in path.split('.') {
        let mut rest = part;
        let name_end = rest.find('[').unwrap_or(rest.len());
        if name_end > 0 {
            out.push(Segment::Field(rest[..name_end].to_string()));
        }
        rest = &rest[name_end..];
        while let Some(stripped) = rest.strip_prefix('[') {
            let close = stripped.find(']')?;
            out.push(Segment::Index(stripped[..close].parse().ok()?));
            rest = &stripped[close + 1..];
        }
        if !rest.is_empty() {
            return None;
        }
    }
    Some(out)
}

/// A position in the source, 1-based.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Position {
    /// Line, from 1.
    pub line: usize,
    /// Column (in characters), from 1.
    pub column: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tok<'a> {
    Open(char),
    Close,
    Comma,
    Colon,
    Ident(&'a str),
    Other,
}

fn tokenize(src: &str) -> Vec<(Tok<'_>, Position)> {
    let mut toks = Vec::new();
    let bytes: Vec<(usize, char)> = src.char_indices().collect();
    let (mut line, mut col) = (1usize, 1usize);
    let mut i = 0;
    let advance = |c: char, line: &mut usize, col: &mut usize| {
        if c == '\n' {
            *line += 1;
            *col = 1;
        } else {
            *col += 1;
        }
    };
    while i < bytes.len() {
        let (off, c) = bytes[i];
        let pos = Position { line, column: col };
        if c == '/' && i + 1 < bytes.len() && bytes[i + 1].1 == '/' {
            while i < bytes.len() && bytes[i].1 != '\n' {
                advance(bytes[i].1, &mut line, &mut col);
                i += 1;
            }
            continue;
        }
        if c == '/' && i + 1 < bytes.len() && bytes[i + 1].1 == '*' {
            // RON block comments nest.
            let mut depth = 0usize;
            while i < bytes.len() {
                if bytes[i].1 == '/' && i + 1 < bytes.len() && bytes[i + 1].1 == '*' {
                    depth += 1;
                    advance('/', &mut line, &mut col);
                    advance('*', &mut line, &mut col);
                    i += 2;
                } else if bytes[i].1 == '*' && i + 1 < bytes.len() && bytes[i + 1].1 == '/' {
                    depth -= 1;
                    advance('*', &mut line, &mut col);
                    advance('/', &mut line, &mut col);
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    advance(bytes[i].1, &mut line, &mut col);
                    i += 1;
                }
            }
            continue;
        }
        if c == '"' {
            advance(c, &mut line, &mut col);
            i += 1;
            while i < bytes.len() {
                let ch = bytes[i].1;
                advance(ch, &mut line, &mut col);
                i += 1;
                if ch == '\\' && i < bytes.len() {
                    advance(bytes[i].1, &mut line, &mut col);
                    i += 1;
                } else if ch == '"' {
                    break;
                }
            }
            toks.push((Tok::Other, pos));
            continue;
        }
        if c.is_alphabetic() || c == '_' {
            let start = off;
            let mut end = off;
            while i < bytes.len() && (bytes[i].1.is_alphanumeric() || bytes[i].1 == '_') {
                end = bytes[i].0 + bytes[i].1.len_utf8();
                advance(bytes[i].1, &mut line, &mut col);
                i += 1;
            }
            toks.push((Tok::Ident(&src[start..end]), pos));
            continue;
        }
        let tok = match c {
            '(' | '[' | '{' => Some(Tok::Open(c)),
            ')' | ']' | '}' => Some(Tok::Close),
            ',' => Some(Tok::Comma),
            ':' => Some(Tok::Colon),
            c if c.is_whitespace() => None,
            _ => Some(Tok::Other),
        };
        if let Some(t) = tok {
            // Collapse runs of value characters (numbers, signs) into one token.
            if !(t == Tok::Other && matches!(toks.last(), Some((Tok::Other, _)))) || c == '"' {
                toks.push((t, pos));
            }
        }
        advance(c, &mut line, &mut col);
        i += 1;
    }
    toks
}

/// Where the value at `path` starts (or, when the path goes deeper than the source spells
/// out, the deepest enclosing value that exists). `None` when nothing of the path matches.
pub fn locate(src: &str, path: &[Segment]) -> Option<Position> {
    let toks = tokenize(src);
    // Skip `#![enable(...)]` attributes: they precede the top-level value.
    let mut start = 0;
    while start + 1 < toks.len()
        && matches!(toks[start].0, Tok::Other)
        && matches!(toks[start + 1].0, Tok::Other | Tok::Open('['))
    {
        // an attribute is `#` `!`? `[` ... `]`
        let mut depth = 0;
        let mut j = start;
        let mut saw_bracket = false;
        while j < toks.len() {
            match toks[j].0 {
                Tok::Open(_) => {
                    depth += 1;
                    saw_bracket = true;
                }
                Tok::Close => {
                    depth -= 1;
                    if depth == 0 {
                        break;
                    }
                }
                _ => {}
            }
            j += 1;
        }
        if !saw_bracket {
            break;
        }
        start = j + 1;
    }
    let mut best = toks.get(start).map(|t| t.1);
    let mut i = start;
    for seg in path {
        // Position `i` at the start of the current value; skip an enum/struct name.
        if let Some((Tok::Ident(_), _)) = toks.get(i)
            && let Some((Tok::Open(_), _)) = toks.get(i + 1)
        {
            i += 1;
        }
        let Some((Tok::Open(_), _)) = toks.get(i) else { return best };
        let mut j = i + 1;
        let mut depth = 0usize;
        let mut index = 0usize;
        let mut found = None;
        let mut at_item_start = true;
        while j < toks.len() {
            let (t, _) = toks[j];
            if depth == 0 {
                match (seg, t) {
                    (_, Tok::Close) => break,
                    (_, Tok::Comma) => {
                        index += 1;
                        at_item_start = true;
                        j += 1;
                        continue;
                    }
                    (Segment::Field(name), Tok::Ident(id)) if at_item_start && id == name => {
                        if let Some((Tok::Colon, _)) = toks.get(j + 1) {
                            found = Some(j + 2);
                            break;
                        }
                    }
                    (Segment::Index(k), _) if at_item_start && index == *k => {
                        found = Some(j);
                        break;
                    }
                    _ => {}
                }
            }
            match t {
                Tok::Open(_) => depth += 1,
                Tok::Close => depth = depth.saturating_sub(1),
                _ => {}
            }
            at_item_start = false;
            j += 1;
        }
        match found {
            Some(k) if k < toks.len() => {
                i = k;
                best = Some(toks[k].1);
            }
            _ => return best,
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    const SRC: &str = r#"#![enable(implicit_some)]
// a comment with robots: [ and ( in it
Experiment(
    name: "x, y",
    robots: [
        Robot(name: "a", body: Unicycle(k_left_sqrt_m: 0.1)),
        Robot(
            name: "b",
            body: Unicycle(
                k_left_sqrt_m: -0.1,
            ),
        ),
    ],
)
"#;

    fn at(path: &str) -> Option<(usize, usize)> {
        locate(SRC, &parse_path(path)?).map(|p| (p.line, p.column))
    }

    #[test]
    fn finds_nested_fields() {
        assert_eq!(at("name"), Some((4, 11)));
        assert_eq!(at("robots[0].body.k_left_sqrt_m"), Some((6, 56)));
        assert_eq!(at("robots[1].body.k_left_sqrt_m"), Some((10, 32)));
        assert_eq!(at("robots[1].name"), Some((8, 19)));
    }

    #[test]
    fn falls_back_to_deepest_existing() {
        assert_eq!(at("robots[1].body.missing"), Some((9, 19)));
        assert_eq!(at("robots[5]"), Some((5, 13)));
    }

    #[test]
    fn parses_paths() {
        assert_eq!(
            parse_path("robots[2].body.k").unwrap(),
            vec![
                Segment::Field("robots".into()),
                Segment::Index(2),
                Segment::Field("body".into()),
                Segment::Field("k".into())
            ]
        );
        assert!(parse_path("a[x]").is_none());
    }
}
