//! The acceptance-criteria language of a test plan: small and strict.
//!
//! ```text
//! criterion  := comparison ( "and" comparison )*
//! comparison := sum ( "<" | "<=" | ">" | ">=" | "==" | "!=" ) sum
//! sum        := product ( ( "+" | "-" ) product )*
//! product    := unary ( ( "*" | "/" ) unary )*
//! unary      := "-" unary | atom
//! atom       := number | "string" | [] | true | false | name | "(" sum ")"
//! name       := word ( "." word )*        e.g. timing.latency.p99_ns, passive.rms_acc_mps2
//! ```
//!
//! Names are parsed here and checked against the step kind's known names when the plan
//! loads ([`super::names`]); values come from the step's JSON report at the end of the
//! step. Arithmetic is on numbers only; `==`/`!=` also compare strings, booleans and the
//! empty list (`trips == []`).

use std::fmt;

/// A value an expression evaluates to.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// A number (JSON integers become f64).
    Num(f64),
    /// A string (`end_reason`, `verdict`).
    Str(String),
    /// A boolean (`fault`, `metrics.wheel_lift_off`).
    Bool(bool),
    /// A list, by its length only: `[]` is the empty list (`trips == []`).
    List(usize),
    /// A JSON null (e.g. `metrics.lift_off_t_s` when no wheel lifted off).
    Null,
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Num(v) => write!(f, "{v}"),
            Value::Str(s) => write!(f, "{s:?}"),
            Value::Bool(b) => write!(f, "{b}"),
            Value::List(0) => write!(f, "[]"),
            Value::List(n) => write!(f, "[{n} items]"),
            Value::Null => write!(f, "null"),
        }
    }
}

/// An arithmetic expression (one side of a comparison).
#[derive(Debug, Clone, PartialEq)]
pub enum Expr {
    /// A literal.
    Lit(Value),
    /// A dotted name into the step's report.
    Name(String),
    /// `-e`.
    Neg(Box<Expr>),
    /// `a op b`, op one of `+ - * /`.
    Bin(char, Box<Expr>, Box<Expr>),
}

/// A comparison operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CmpOp {
    /// `<`
    Lt,
    /// `<=`
    Le,
    /// `>`
    Gt,
    /// `>=`
    Ge,
    /// `==`
    Eq,
    /// `!=`
    Ne,
}

impl CmpOp {
    /// The operator as written.
    pub fn as_str(self) -> &'static str {
        match self {
            CmpOp::Lt => "<",
            CmpOp::Le => "<=",
            CmpOp::Gt => ">",
            CmpOp::Ge => ">=",
            CmpOp::Eq => "==",
            CmpOp::Ne => "!=",
        }
    }
}

/// One comparison: `left op right`.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The measured side (by convention; both sides may hold names).
    pub left: Expr,
    /// The operator.
    pub op: CmpOp,
    /// The bound.
    pub right: Expr,
}

/// A parsed criterion: its comparisons, all of which must hold.
#[derive(Debug, Clone, PartialEq)]
pub struct Criterion {
    /// The criterion as written in the plan.
    pub text: String,
    /// Joined by `and`.
    pub all: Vec<Comparison>,
}

/// How one comparison came out.
#[derive(Debug, Clone, PartialEq)]
pub struct Judged {
    /// The comparison's text, e.g. `timing.overruns <= 5`.
    pub text: String,
    /// The left side's value (the measured one).
    pub measured: Result<Value, String>,
    /// The right side's value (the bound).
    pub bound: Result<Value, String>,
    /// Whether it holds (false when a side could not be evaluated).
    pub pass: bool,
}

impl Criterion {
    /// Parses `text`; the error says where and what was expected.
    pub fn parse(text: &str) -> Result<Self, String> {
        let toks = lex(text)?;
        let mut p = Parser { toks, at: 0 };
        let mut all = vec![p.comparison()?];
        while p.eat(&Tok::And) {
            all.push(p.comparison()?);
        }
        if let Some(t) = p.toks.get(p.at) {
            return Err(format!(
                "unexpected `{t}` after a complete criterion: expected `and` or the end"
            ));
        }
        Ok(Self {
            text: text.to_string(),
            all,
        })
    }

    /// Every name the criterion reads, in order.
    pub fn names(&self) -> Vec<&str> {
        fn walk<'a>(e: &'a Expr, out: &mut Vec<&'a str>) {
            match e {
                Expr::Name(n) => out.push(n),
                Expr::Neg(a) => walk(a, out),
                Expr::Bin(_, a, b) => {
                    walk(a, out);
                    walk(b, out);
                }
                Expr::Lit(_) => {}
            }
        }
        let mut out = Vec::new();
        for c in &self.all {
            walk(&c.left, &mut out);
            walk(&c.right, &mut out);
        }
        out
    }

    /// Evaluates every comparison with `lookup` giving a name's value.
    pub fn judge(&self, lookup: &dyn Fn(&str) -> Result<Value, String>) -> Vec<Judged> {
        self.all
            .iter()
            .map(|c| {
                let measured = eval(&c.left, lookup);
                let bound = eval(&c.right, lookup);
                let pass = match (&measured, &bound) {
                    (Ok(a), Ok(b)) => compare(a, c.op, b).unwrap_or(false),
                    _ => false,
                };
                Judged {
                    text: format!("{} {} {}", show(&c.left), c.op.as_str(), show(&c.right)),
                    measured,
                    bound,
                    pass,
                }
            })
            .collect()
    }
}

/// The expression as text, fully parenthesised where it nests.
pub fn show(e: &Expr) -> String {
    match e {
        Expr::Lit(v) => v.to_string(),
        Expr::Name(n) => n.clone(),
        Expr::Neg(a) => format!("-{}", show_atom(a)),
        Expr::Bin(op, a, b) => format!("{} {op} {}", show_atom(a), show_atom(b)),
    }
}

fn show_atom(e: &Expr) -> String {
    match e {
        Expr::Bin(..) => format!("({})", show(e)),
        _ => show(e),
    }
}

fn eval(e: &Expr, lookup: &dyn Fn(&str) -> Result<Value, String>) -> Result<Value, String> {
    match e {
        Expr::Lit(v) => Ok(v.clone()),
        Expr::Name(n) => lookup(n),
        Expr::Neg(a) => Ok(Value::Num(-num(&eval(a, lookup)?, "`-`")?)),
        Expr::Bin(op, a, b) => {
            let what = format!("`{op}`");
            let x = num(&eval(a, lookup)?, &what)?;
            let y = num(&eval(b, lookup)?, &what)?;
            Ok(Value::Num(match op {
                '+' => x + y,
                '-' => x - y,
                '*' => x * y,
                _ => x / y,
            }))
        }
    }
}

fn num(v: &Value, what: &str) -> Result<f64, String> {
    match v {
        Value::Num(x) => Ok(*x),
        other => Err(format!("{what} needs numbers, got {other}")),
    }
}

/// `a op b`; `None` when the two cannot be compared that way (a type mismatch, NaN).
fn compare(a: &Value, op: CmpOp, b: &Value) -> Option<bool> {
    use std::cmp::Ordering;
    let ord = match (a, b) {
        (Value::Num(x), Value::Num(y)) => x.partial_cmp(y)?,
        (Value::Str(x), Value::Str(y)) if matches!(op, CmpOp::Eq | CmpOp::Ne) => x.cmp(y),
        (Value::Bool(x), Value::Bool(y)) if matches!(op, CmpOp::Eq | CmpOp::Ne) => x.cmp(y),
        (Value::List(x), Value::List(y)) if matches!(op, CmpOp::Eq | CmpOp::Ne) => x.cmp(y),
        _ => return None,
    };
    Some(match op {
        CmpOp::Lt => ord == Ordering::Less,
        CmpOp::Le => ord != Ordering::Greater,
        CmpOp::Gt => ord == Ordering::Greater,
        CmpOp::Ge => ord != Ordering::Less,
        CmpOp::Eq => ord == Ordering::Equal,
        CmpOp::Ne => ord != Ordering::Equal,
    })
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Num(f64),
    Str(String),
    Name(String),
    EmptyList,
    And,
    True,
    False,
    Op(&'static str),
    Open,
    Close,
}

impl fmt::Display for Tok {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Tok::Num(v) => write!(f, "{v}"),
            Tok::Str(s) => write!(f, "{s:?}"),
            Tok::Name(n) => write!(f, "{n}"),
            Tok::EmptyList => write!(f, "[]"),
            Tok::And => write!(f, "and"),
            Tok::True => write!(f, "true"),
            Tok::False => write!(f, "false"),
            Tok::Op(o) => write!(f, "{o}"),
            Tok::Open => write!(f, "("),
            Tok::Close => write!(f, ")"),
        }
    }
}

fn lex(text: &str) -> Result<Vec<Tok>, String> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        let rest = &text[i..];
        if c.is_ascii_whitespace() {
            i += 1;
        } else if c.is_ascii_digit() || (c == b'.' && b.get(i + 1).is_some_and(u8::is_ascii_digit))
        {
            let end = rest
                .find(|ch: char| {
                    !(ch.is_ascii_digit() || ch == '.' || ch == 'e' || ch == 'E' || ch == '_')
                })
                .unwrap_or(rest.len());
            // An exponent's sign: 1e-3.
            let mut end = end;
            if rest[..end].ends_with(['e', 'E']) && rest[end..].starts_with(['-', '+']) {
                end += 1 + rest[end + 1..]
                    .find(|ch: char| !ch.is_ascii_digit())
                    .unwrap_or(rest.len() - end - 1);
            }
            let lit = rest[..end].replace('_', "");
            let v: f64 = lit
                .parse()
                .map_err(|_| format!("`{}` is not a number", &rest[..end]))?;
            out.push(Tok::Num(v));
            i += end;
        } else if c == b'"' {
            let end = rest[1..]
                .find('"')
                .ok_or_else(|| format!("unterminated string at `{rest}`"))?;
            out.push(Tok::Str(rest[1..1 + end].to_string()));
            i += end + 2;
        } else if c.is_ascii_alphabetic() || c == b'_' {
            let end = rest
                .find(|ch: char| !(ch.is_ascii_alphanumeric() || ch == '_' || ch == '.'))
                .unwrap_or(rest.len());
            let word = &rest[..end];
            if word.ends_with('.') || word.contains("..") {
                return Err(format!(
                    "`{word}`: expected a dotted name such as `timing.overruns`"
                ));
            }
            out.push(match word {
                "and" => Tok::And,
                "true" => Tok::True,
                "false" => Tok::False,
                "or" | "not" => {
                    return Err(format!(
                        "`{word}`: the criteria language has only `and` (write two criteria, or one with `and`)"
                    ))
                }
                _ => Tok::Name(word.to_string()),
            });
            i += end;
        } else if rest.starts_with("[]") {
            out.push(Tok::EmptyList);
            i += 2;
        } else {
            let op = ["<=", ">=", "==", "!=", "<", ">", "+", "-", "*", "/", "(", ")"]
                .into_iter()
                .find(|o| rest.starts_with(o))
                .ok_or_else(|| {
                    format!(
                        "unexpected `{}`: expected a number, a name, a \"string\", [], an operator (< <= > >= == != + - * /) or parentheses",
                        rest.chars().next().unwrap_or(' ')
                    )
                })?;
            out.push(match op {
                "(" => Tok::Open,
                ")" => Tok::Close,
                o => Tok::Op(o),
            });
            i += op.len();
        }
    }
    Ok(out)
}

struct Parser {
    toks: Vec<Tok>,
    at: usize,
}

impl Parser {
    fn peek(&self) -> Option<&Tok> {
        self.toks.get(self.at)
    }

    fn eat(&mut self, t: &Tok) -> bool {
        if self.peek() == Some(t) {
            self.at += 1;
            true
        } else {
            false
        }
    }

    fn comparison(&mut self) -> Result<Comparison, String> {
        let left = self.sum()?;
        let op = match self.peek() {
            Some(Tok::Op("<")) => CmpOp::Lt,
            Some(Tok::Op("<=")) => CmpOp::Le,
            Some(Tok::Op(">")) => CmpOp::Gt,
            Some(Tok::Op(">=")) => CmpOp::Ge,
            Some(Tok::Op("==")) => CmpOp::Eq,
            Some(Tok::Op("!=")) => CmpOp::Ne,
            Some(t) => {
                return Err(format!(
                    "unexpected `{t}` after `{}`: expected a comparison (< <= > >= == !=)",
                    show(&left)
                ))
            }
            None => {
                return Err(format!(
                    "`{}` is not a comparison: expected e.g. `{} <= 1.0`",
                    show(&left),
                    show(&left)
                ))
            }
        };
        self.at += 1;
        let right = self.sum()?;
        Ok(Comparison { left, op, right })
    }

    fn sum(&mut self) -> Result<Expr, String> {
        let mut e = self.product()?;
        while let Some(Tok::Op(o @ ("+" | "-"))) = self.peek().cloned() {
            self.at += 1;
            let r = self.product()?;
            e = Expr::Bin(if o == "+" { '+' } else { '-' }, Box::new(e), Box::new(r));
        }
        Ok(e)
    }

    fn product(&mut self) -> Result<Expr, String> {
        let mut e = self.unary()?;
        while let Some(Tok::Op(o @ ("*" | "/"))) = self.peek().cloned() {
            self.at += 1;
            let r = self.unary()?;
            e = Expr::Bin(if o == "*" { '*' } else { '/' }, Box::new(e), Box::new(r));
        }
        Ok(e)
    }

    fn unary(&mut self) -> Result<Expr, String> {
        if self.eat(&Tok::Op("-")) {
            return Ok(Expr::Neg(Box::new(self.unary()?)));
        }
        self.atom()
    }

    fn atom(&mut self) -> Result<Expr, String> {
        let t = self
            .peek()
            .cloned()
            .ok_or("the criterion ends early: expected a number, a name or `(`")?;
        self.at += 1;
        Ok(match t {
            Tok::Num(v) => Expr::Lit(Value::Num(v)),
            Tok::Str(s) => Expr::Lit(Value::Str(s)),
            Tok::EmptyList => Expr::Lit(Value::List(0)),
            Tok::True => Expr::Lit(Value::Bool(true)),
            Tok::False => Expr::Lit(Value::Bool(false)),
            Tok::Name(n) => Expr::Name(n),
            Tok::Open => {
                let e = self.sum()?;
                if !self.eat(&Tok::Close) {
                    return Err(format!("`({}`: expected `)`", show(&e)));
                }
                e
            }
            other => {
                return Err(format!(
                    "unexpected `{other}`: expected a number, a name, a \"string\", [] or `(`"
                ))
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lookup(n: &str) -> Result<Value, String> {
        match n {
            "a" => Ok(Value::Num(2.0)),
            "passive.a" => Ok(Value::Num(4.0)),
            "trips" => Ok(Value::List(0)),
            "verdict" => Ok(Value::Str("PASS".into())),
            other => Err(format!("no {other}")),
        }
    }

    fn holds(text: &str) -> bool {
        Criterion::parse(text)
            .unwrap_or_else(|e| panic!("{text}: {e}"))
            .judge(&lookup)
            .iter()
            .all(|j| j.pass)
    }

    #[test]
    fn precedence_parentheses_and_and() {
        assert!(holds("a <= 0.75 * passive.a"));
        assert!(!holds("a <= 0.25 * passive.a"));
        assert!(holds("a + 2 * 3 == 8"));
        assert!(holds("(a + 2) * 3 == 12"));
        assert!(holds("-a + 4 == 2 and a / 4 == 0.5"));
        assert!(!holds("a == 2 and a != 2"));
        assert!(holds("1e-3 < 2.5e+1"));
        assert!(holds("trips == [] and verdict == \"PASS\""));
        assert!(!holds("verdict != \"PASS\""));
        // Mismatched types never pass.
        assert!(!holds("verdict < 3"));
        assert!(!holds("trips + 1 == 1"));
    }

    #[test]
    fn names_are_listed() {
        let c = Criterion::parse("a <= 0.75 * passive.a and trips == []").unwrap();
        assert_eq!(c.names(), ["a", "passive.a", "trips"]);
    }

    #[test]
    fn malformed_criteria_are_refused_with_what_was_expected() {
        for (text, want) in [
            ("a", "not a comparison"),
            ("a <= ", "ends early"),
            ("a <= (1 + 2", "expected `)`"),
            ("a <= 1 2", "after a complete criterion"),
            ("a or b", "only `and`"),
            ("a <= 1 # x", "unexpected `#`"),
            ("a. <= 1", "dotted name"),
            ("\"x <= 1", "unterminated"),
        ] {
            let e = Criterion::parse(text).unwrap_err();
            assert!(e.contains(want), "{text}: {e}");
        }
    }

    #[test]
    fn the_judged_comparison_carries_its_measured_value_and_bound() {
        let c = Criterion::parse("a <= 0.25 * passive.a").unwrap();
        let j = &c.judge(&lookup)[0];
        assert_eq!(j.measured, Ok(Value::Num(2.0)));
        assert_eq!(j.bound, Ok(Value::Num(1.0)));
        assert!(!j.pass);
        assert_eq!(j.text, "a <= 0.25 * passive.a");
    }
}
