//! The check of a navigation layout given with a job (`layout` of TrainJob, EvaluateJob,
//! FineTuneJob) at submission, so that a bad grid is refused before anything starts.
//!
//! The rules are those of `hrl_envs.grid.parse_layout` (the task suite stays the authority:
//! it checks the layout again when the job's envs are made, and also refuses a box too small
//! for a target to spawn in, a geometric rule not repeated here). Rows and columns in the
//! messages are 0-based, row 0 being the grid's first line once comment lines (starting
//! with '#') and leading blank lines are dropped, as in Python's messages. A test runs both
//! checkers on the same grids and compares their verdicts and places.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

/// Rows and columns of a layout, each: at least an open cell and its walls, at most 32.
pub const MIN_SIZE: usize = 3;
pub const MAX_SIZE: usize = 32;
/// Bytes of a layout's text, comments included.
pub const MAX_BYTES: usize = 16 * 1024;

type Cell = (i64, i64);

fn at((r, c): Cell) -> String {
    format!("row {r}, column {c}")
}

/// Checks `text` as the layout of a maze task (`maze`: exactly one 'G', at the
/// corridor-centre cell furthest from 'P') or of a box task (no 'G').
pub fn check(text: &str, maze: bool) -> Result<(), String> {
    if text.len() > MAX_BYTES {
        return Err(format!(
            "{} bytes; a layout has at most {MAX_BYTES}",
            text.len()
        ));
    }
    let mut lines: Vec<&str> = text
        .lines()
        .map(|l| l.trim_end_matches('\r'))
        .filter(|l| !l.starts_with('#'))
        .collect();
    while lines.last().is_some_and(|l| l.trim().is_empty()) {
        lines.pop();
    }
    while lines.first().is_some_and(|l| l.trim().is_empty()) {
        lines.remove(0);
    }
    if lines.is_empty() {
        return Err("the layout is empty".into());
    }
    let height = lines.len();
    let width = lines.iter().map(|l| l.chars().count()).max().unwrap_or(0);
    for (what, n) in [("rows", height), ("columns", width)] {
        if n > MAX_SIZE {
            return Err(format!(
                "too big: {n} {what}, at most {MAX_SIZE} allowed ({what} {MAX_SIZE} to {}, \
                 0-based, are beyond the limit)",
                n - 1
            ));
        }
        if n < MIN_SIZE {
            return Err(format!(
                "too small: {n} {what}, at least {MIN_SIZE} needed (an open cell and the \
                 walls around it)"
            ));
        }
    }
    let mut free = BTreeSet::new();
    let mut walls = BTreeSet::new();
    let (mut starts, mut goals) = (Vec::new(), Vec::new());
    for (r, line) in lines.iter().enumerate() {
        for (c, ch) in line.chars().enumerate() {
            let cell = (r as i64, c as i64);
            match ch {
                '.' | 'P' | 'G' => {
                    free.insert(cell);
                    if ch == 'P' {
                        starts.push(cell);
                    } else if ch == 'G' {
                        goals.push(cell);
                    }
                }
                '1'..='9' => {
                    walls.insert(cell);
                }
                ' ' => {}
                other => {
                    return Err(format!(
                        "unknown character {other:?} at {} (0-based); allowed: '.', 'P', 'G', \
                         '1'-'9', space",
                        at(cell)
                    ))
                }
            }
        }
    }
    let places = |cells: &[Cell]| cells.iter().map(|&c| at(c)).collect::<Vec<_>>().join("; ");
    if starts.len() != 1 {
        let mut message = format!("needs exactly one 'P' (the start), has {}", starts.len());
        if !starts.is_empty() {
            message.push_str(&format!(": at {} (0-based)", places(&starts)));
        }
        return Err(message);
    }
    if goals.len() > 1 {
        return Err(format!(
            "has {} 'G' cells, at most 1 allowed: at {} (0-based)",
            goals.len(),
            places(&goals)
        ));
    }
    let neighbours = |(r, c): Cell| [(r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)];
    for &cell in &free {
        for nb in neighbours(cell) {
            if !free.contains(&nb) && !walls.contains(&nb) {
                let outside =
                    !(0..height as i64).contains(&nb.0) || !(0..width as i64).contains(&nb.1);
                return Err(format!(
                    "open cell at {} (0-based) is not enclosed: its neighbour at {} is {}; \
                     close the wall there",
                    at(cell),
                    at(nb),
                    if outside { "outside the grid" } else { "void" }
                ));
            }
        }
    }
    let start = starts[0];
    let mut distance = BTreeMap::from([(start, 0u32)]);
    let mut queue = VecDeque::from([start]);
    while let Some(cell) = queue.pop_front() {
        for nb in neighbours(cell) {
            if free.contains(&nb) && !distance.contains_key(&nb) {
                distance.insert(nb, distance[&cell] + 1);
                queue.push_back(nb);
            }
        }
    }
    if let Some(&cell) = free.iter().find(|c| !distance.contains_key(c)) {
        return Err(format!(
            "open cell at {} (0-based) cannot be reached from 'P' at {}; wall it off or \
             connect it",
            at(cell),
            at(start)
        ));
    }
    // The corridor-centre cell (all 8 neighbours open) furthest from 'P' by path; ties to
    // the smallest (row, column); every reachable cell if no cell is a centre.
    let centre =
        |&(r, c): &Cell| (-1..=1).all(|dr| (-1..=1).all(|dc| free.contains(&(r + dr, c + dc))));
    let mut candidates: Vec<Cell> = distance.keys().copied().filter(centre).collect();
    if candidates.is_empty() {
        candidates = distance.keys().copied().collect();
    }
    let furthest = *candidates
        .iter()
        .min_by_key(|&&cell| (std::cmp::Reverse(distance[&cell]), cell))
        .expect("the start is reachable");
    match (maze, goals.first()) {
        (true, None) => Err(if furthest != start {
            format!(
                "is for a maze task and needs exactly one 'G' (the fixed goal), has none; put \
                 it on the corridor-centre cell furthest from 'P': {} (0-based)",
                at(furthest)
            )
        } else {
            "is for a maze task and needs exactly one 'G' (the fixed goal), has none; and no \
             cell can hold it: the corridor-centre cell furthest from 'P' is P's own; make \
             the corridor longer"
                .into()
        }),
        (false, Some(&goal)) => Err(format!(
            "is for a box task (the target re-spawns at random) and must have no 'G', has one \
             at {} (0-based); make it '.'",
            at(goal)
        )),
        (true, Some(&goal)) if goal != furthest => Err(format!(
            "'G' at {} (0-based) is not the corridor-centre cell furthest from 'P' by path \
             ({})",
            at(goal),
            at(furthest)
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BOX: &str = "11111\n1...1\n1.P.1\n1...1\n11111\n";
    const MAZE: &str = "# a corridor\n1111111\n1P....1\n1.....1\n1.....1\n1111111\n";

    /// The grids of the cross-check and what each must get: None (accepted) or the text the
    /// message must contain.
    pub(crate) fn cases() -> Vec<(&'static str, String, bool, Option<&'static str>)> {
        vec![
            ("box", BOX.into(), false, None),
            (
                "box with a G",
                BOX.replacen("...1\n1.P", "..G1\n1.P", 1),
                false,
                Some("row 1, column 3"),
            ),
            (
                "open wall",
                BOX.replacen("1...1\n1.P", "1....\n1.P", 1),
                false,
                Some("not enclosed"),
            ),
            (
                "void inside",
                BOX.replacen("1...1\n1.P", "1. .1\n1.P", 1),
                false,
                Some("is void"),
            ),
            (
                "two starts",
                BOX.replacen("1...1", "1.P.1", 1),
                false,
                Some("has 2"),
            ),
            ("no start", BOX.replace('P', "."), false, Some("has 0")),
            (
                "unknown char",
                BOX.replacen('.', "x", 1),
                false,
                Some("'x' at row 1, column 1"),
            ),
            (
                "too big",
                format!("{}\n", "1".repeat(33)).repeat(3),
                false,
                Some("33 columns"),
            ),
            ("too small", "111\n1P1\n".into(), false, Some("2 rows")),
            (
                "unreachable",
                "1111111\n1P.1.11\n1111111\n".into(),
                false,
                Some("row 1, column 4"),
            ),
            ("maze without G", MAZE.into(), true, Some("row 2, column 4")),
            (
                "maze",
                MAZE.replacen("1.....1\n1.....1\n1111111", "1...G.1\n1.....1\n1111111", 1),
                true,
                None,
            ),
            (
                "maze with G",
                MAZE.replacen("1.....1\n1111111", "1....G1\n1111111", 1),
                true,
                Some("'G' at row 3, column 5"),
            ),
            (
                "maze G at the furthest centre",
                MAZE.replacen("1.....1\n1.....1\n1111111", "1....G1\n1.....1\n1111111", 1),
                true,
                Some("not the corridor-centre"),
            ),
            ("empty", "# only a comment\n\n".into(), false, Some("empty")),
        ]
    }

    #[test]
    fn layouts_are_checked_with_the_place_of_what_is_wrong() {
        for (what, text, maze, expected) in cases() {
            match (check(&text, maze), expected) {
                (Ok(()), None) => {}
                (Err(e), Some(part)) => assert!(e.contains(part), "{what}: {e}"),
                (got, expected) => panic!("{what}: got {got:?}, expected {expected:?}"),
            }
        }
    }

    /// Every case through `hrl_envs.grid.parse_layout` in the venv's Python: the same
    /// verdict, and a refusal's message names the same place.
    #[test]
    fn the_task_suite_agrees_on_every_case() {
        let Ok(python) = std::env::var("PYO3_PYTHON") else {
            panic!("PYO3_PYTHON is unset: run `make setup` (it writes .cargo/config.toml)");
        };
        let envs = std::env::var("HRL_ENVS_PATH").expect("HRL_ENVS_PATH (make setup)");
        let cases = cases();
        let input: Vec<serde_json::Value> = cases
            .iter()
            .map(|(_, text, maze, _)| serde_json::json!({"text": text, "maze": maze}))
            .collect();
        let script = "import json, sys\nfrom hrl_envs.grid import parse_layout\nout = []\n\
                      for case in json.load(sys.stdin):\n    try:\n        \
                      parse_layout(case['text'], name='custom', maze=case['maze'])\n        \
                      out.append(None)\n    except ValueError as e:\n        \
                      out.append(str(e))\nprint(json.dumps(out))\n";
        let mut child = std::process::Command::new(python)
            .args(["-c", script])
            .env("PYTHONPATH", envs)
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        use std::io::Write;
        child
            .stdin
            .take()
            .unwrap()
            .write_all(serde_json::to_string(&input).unwrap().as_bytes())
            .unwrap();
        let output = child.wait_with_output().unwrap();
        assert!(output.status.success());
        let verdicts: Vec<Option<String>> = serde_json::from_slice(&output.stdout).unwrap();
        for ((what, text, maze, _), python) in cases.iter().zip(verdicts) {
            let rust = check(text, *maze);
            match (&rust, &python) {
                (Ok(()), None) => {}
                (Err(r), Some(p)) => {
                    // Every "row R, column C" of Rust's message is in Python's too.
                    let places = |s: &str| {
                        s.match_indices("row ")
                            .filter_map(|(i, _)| {
                                let rest = &s[i + 4..];
                                let row: String =
                                    rest.chars().take_while(char::is_ascii_digit).collect();
                                let rest = rest[row.len()..].strip_prefix(", column ")?;
                                let col: String =
                                    rest.chars().take_while(char::is_ascii_digit).collect();
                                Some((row, col))
                            })
                            .collect::<Vec<_>>()
                    };
                    assert_eq!(places(r), places(p), "{what}: rust {r:?}, python {p:?}");
                }
                _ => panic!("{what}: rust {rust:?}, python {python:?}"),
            }
        }
    }
}
