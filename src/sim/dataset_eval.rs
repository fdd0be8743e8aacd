//! Scoring the locator on a dataset of recordings with ground truth (`fishloc eval --dataset`,
//! docs/DATASETS.md): [`locate_all`] locates each recording as `fishloc locate` does, [`score`]
//! compares the answers with the truth (pure), [`format_scores`] prints the figures.
//!
//! Input: a [`Dataset`]. Output: overall and per group (`kind`, `snr_db`, `format`, `ppm`): the
//! fixes over the solvable recordings, the false fixes over those that must give none, the 3D,
//! horizontal and vertical errors, how often the true error lies inside the reported 95 %
//! radius (half-height), and the fixes that are wrong and presented as good.

use std::collections::BTreeMap;

use crate::core::arrivals::LocateHints;
use crate::core::pipeline::{Locator, Status};
use crate::core::refine::RefitCounts;
use crate::io::dataset::{Dataset, Expected, Truth};
use crate::io::wav::{RecordingReader, WavError};
use crate::sim::eval::{is_wrong_and_good, ErrorStats, FixErrors, WRONG_ERROR_M, WRONG_ERROR_RATIO};

/// A recording is solvable when a fix is expected and its true GDOP is at most this: the
/// default `solver.gdop_limit`, fixed for scoring whatever the configuration says. Above it a
/// fix and a GDOP rejection are both right.
pub const SOLVABLE_GDOP: f64 = 20.0;

/// What the locator said about one recording: all a score needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Located {
    pub status: Status,
    pub reason_code: Option<&'static str>,
    pub fix: Option<ReportedFix>,
    /// How its refits fared.
    pub refits: RefitCounts,
}

/// A fix's position and its reported 95 % error (the record's `error_m`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReportedFix {
    pub position_m: [f64; 3],
    pub horizontal_95_m: f64,
    pub vertical_95_m: f64,
}

/// Locates every recording with its configuration: read with [`RecordingReader`] (the
/// configuration's channel choice, DC removed), [`Locator::locate_capture`] with the hints
/// `fishloc locate` gives by default. The truth stays here.
pub fn locate_all(dataset: &Dataset) -> Result<Vec<Located>, WavError> {
    let mut located = vec![None; dataset.recordings.len()];
    let mut reader = RecordingReader::default();
    let mut samples = Vec::new();
    for (index, (_, config)) in dataset.configs.iter().enumerate() {
        let setup = config.setup();
        let mut locator = Locator::new(&setup);
        let hints = LocateHints::from_setup(&setup);
        for (slot, recording) in located.iter_mut().zip(&dataset.recordings) {
            if recording.config != index {
                continue;
            }
            let capture = reader.read(&recording.path, config, &mut samples)?;
            let before = *locator.refit_counts();
            let outcome = locator.locate_capture(&samples, &capture, &hints);
            *slot = Some(Located {
                refits: locator.refit_counts().since(&before),
                status: outcome.verdict.status(),
                reason_code: outcome.verdict.reason_code(),
                fix: outcome.verdict.fix().map(|s| ReportedFix {
                    position_m: s.position_m,
                    horizontal_95_m: s.error.horizontal_95_m,
                    vertical_95_m: s.error.vertical_95_m,
                }),
            });
        }
    }
    Ok(located
        .into_iter()
        .map(|l| l.expect("every recording names one of the configurations"))
        .collect())
}

/// "refits: ..." over every recording ([`RefitCounts::summary`]).
pub fn format_refits(located: &[Located]) -> String {
    let mut all = RefitCounts::default();
    located.iter().for_each(|l| all.add(&l.refits));
    format!("refits: {}\n", all.summary())
}

/// How one recording's answer scores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Judgement {
    /// A fix where one was expected (errors below tell how good), or a refusal where none was.
    Right,
    /// A solvable recording without a fix.
    Lost,
    /// True GDOP above [`SOLVABLE_GDOP`]: refused for its GDOP (a fix there is `Right`).
    RefusedHighGdop,
    /// True GDOP above [`SOLVABLE_GDOP`], no fix and another reason.
    LostHighGdop,
    /// A fix where none may be.
    FalseFix,
    /// A fix far off and presented as good (it may also be a false fix: that one wins).
    WrongAndGood,
}

impl Judgement {
    pub fn name(self) -> &'static str {
        match self {
            Judgement::Right => "right",
            Judgement::Lost => "lost",
            Judgement::RefusedHighGdop => "refused_high_gdop",
            Judgement::LostHighGdop => "lost_high_gdop",
            Judgement::FalseFix => "false_fix",
            Judgement::WrongAndGood => "wrong_and_good",
        }
    }
}

/// One recording's score.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingScore {
    pub file: String,
    pub status: Status,
    pub reason_code: Option<&'static str>,
    pub judgement: Judgement,
    /// For a fix of a recording with a true position.
    pub errors: Option<FixErrors>,
    pub reported: Option<ReportedFix>,
}

/// The figures over a set of recordings.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Summary {
    pub recordings: usize,
    pub solvable: usize,
    pub solvable_fixed: usize,
    /// Expected a fix, true GDOP above [`SOLVABLE_GDOP`]; and of them, a fix or a GDOP refusal.
    pub high_gdop: usize,
    pub high_gdop_right: usize,
    /// Expected `no_fix` or `no_signal`; and of them, fixed.
    pub expected_none: usize,
    pub false_fixes: usize,
    /// Over every fix of a recording with a true position.
    pub error_3d: Option<ErrorStats>,
    pub error_horizontal: Option<ErrorStats>,
    pub error_vertical: Option<ErrorStats>,
    pub scored_fixes: usize,
    pub inside_horizontal_95: usize,
    pub inside_vertical_95: usize,
    pub wrong_and_good: usize,
}

/// The overall summary, one per value of each grouping column present, and each recording's.
#[derive(Debug, Clone, PartialEq)]
pub struct Scores {
    pub all: Summary,
    /// (column, value, summary), by column then value.
    pub groups: Vec<(&'static str, String, Summary)>,
    pub recordings: Vec<RecordingScore>,
}

/// Judges one answer against its truth.
pub fn judge(truth: &Truth, located: &Located) -> RecordingScore {
    let fix = located.fix.filter(|_| located.status == Status::Fix);
    let errors = fix.zip(truth.pos).map(|(f, p)| FixErrors::between(f.position_m, p));
    let wrong_and_good = fix
        .zip(errors)
        .is_some_and(|(f, e)| is_wrong_and_good(&e, f.horizontal_95_m, f.vertical_95_m));
    let judgement = match (truth.expected, fix.is_some()) {
        (Expected::NoFix | Expected::NoSignal, true) => Judgement::FalseFix,
        (Expected::NoFix | Expected::NoSignal, false) => Judgement::Right,
        (Expected::Fix, true) if wrong_and_good => Judgement::WrongAndGood,
        (Expected::Fix, true) => Judgement::Right,
        (Expected::Fix, false) if is_solvable(truth) => Judgement::Lost,
        (Expected::Fix, false) if located.reason_code == Some("gdop") => Judgement::RefusedHighGdop,
        (Expected::Fix, false) => Judgement::LostHighGdop,
    };
    RecordingScore {
        file: truth.file.clone(),
        status: located.status,
        reason_code: located.reason_code,
        judgement,
        errors,
        reported: fix,
    }
}

/// A fix is expected and the true GDOP is known and at most [`SOLVABLE_GDOP`].
pub fn is_solvable(truth: &Truth) -> bool {
    truth.expected == Expected::Fix && truth.gdop.is_some_and(|g| g <= SOLVABLE_GDOP)
}

/// Sums up the recordings (truth and score side by side).
pub fn summarize<'a>(scored: impl IntoIterator<Item = (&'a Truth, &'a RecordingScore)>) -> Summary {
    let mut s = Summary::default();
    let (mut e3, mut eh, mut ev) = (Vec::new(), Vec::new(), Vec::new());
    for (truth, score) in scored {
        s.recordings += 1;
        let fixed = score.status == Status::Fix;
        if truth.expected == Expected::Fix {
            if is_solvable(truth) {
                s.solvable += 1;
                s.solvable_fixed += usize::from(fixed);
            } else {
                s.high_gdop += 1;
                s.high_gdop_right += usize::from(fixed || score.judgement == Judgement::RefusedHighGdop);
            }
        } else {
            s.expected_none += 1;
            s.false_fixes += usize::from(fixed);
        }
        if let (Some(e), Some(r)) = (score.errors, score.reported) {
            e3.push(e.error_3d);
            eh.push(e.horizontal);
            ev.push(e.vertical);
            s.scored_fixes += 1;
            s.inside_horizontal_95 += usize::from(e.horizontal <= r.horizontal_95_m);
            s.inside_vertical_95 += usize::from(e.vertical <= r.vertical_95_m);
            s.wrong_and_good += usize::from(is_wrong_and_good(&e, r.horizontal_95_m, r.vertical_95_m));
        }
    }
    s.error_3d = ErrorStats::of(&mut e3);
    s.error_horizontal = ErrorStats::of(&mut eh);
    s.error_vertical = ErrorStats::of(&mut ev);
    s
}

/// A grouping column's value as a label ("-" where the line has none).
type GroupKey = fn(&Truth) -> Option<String>;

/// The grouping columns, in the order they are printed. Numbers sort numerically.
const GROUPS: [(&str, GroupKey); 4] = [
    ("kind", |t| t.kind.clone()),
    ("snr_db", |t| t.snr_db.map(number_label)),
    ("format", |t| t.format.clone()),
    ("ppm", |t| t.ppm.map(number_label)),
];

fn number_label(v: f64) -> String {
    format!("{v}")
}

/// Scores each answer (`located[i]` is `truths[i]`'s) and sums up overall and per group. A
/// grouping column no line has makes no group.
pub fn score(truths: &[Truth], located: &[Located]) -> Scores {
    assert_eq!(truths.len(), located.len(), "one answer per recording");
    let recordings: Vec<RecordingScore> = truths.iter().zip(located).map(|(t, l)| judge(t, l)).collect();
    let all = summarize(truths.iter().zip(&recordings));
    let mut groups = Vec::new();
    for (column, key) in GROUPS {
        if truths.iter().all(|t| key(t).is_none()) {
            continue;
        }
        let mut by_value: BTreeMap<(u8, OrderedLabel), Vec<usize>> = BTreeMap::new();
        for (i, t) in truths.iter().enumerate() {
            let label = key(t);
            let order = (
                u8::from(label.is_none()),
                OrderedLabel::of(label.unwrap_or_else(|| "-".into())),
            );
            by_value.entry(order).or_default().push(i);
        }
        for ((_, label), members) in by_value {
            let summary = summarize(members.iter().map(|&i| (&truths[i], &recordings[i])));
            groups.push((column, label.text, summary));
        }
    }
    Scores {
        all,
        groups,
        recordings,
    }
}

/// A label ordered as a number when it is one (`-100` before `20`), else as text after numbers.
#[derive(Debug, Clone, PartialEq)]
struct OrderedLabel {
    number: Option<f64>,
    text: String,
}

impl OrderedLabel {
    fn of(text: String) -> OrderedLabel {
        OrderedLabel {
            number: text.parse().ok(),
            text,
        }
    }
}

impl Eq for OrderedLabel {}

impl PartialOrd for OrderedLabel {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for OrderedLabel {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        match (self.number, other.number) {
            (Some(a), Some(b)) => a.total_cmp(&b).then_with(|| self.text.cmp(&other.text)),
            (Some(_), None) => std::cmp::Ordering::Less,
            (None, Some(_)) => std::cmp::Ordering::Greater,
            (None, None) => self.text.cmp(&other.text),
        }
    }
}

fn percent(part: usize, whole: usize) -> String {
    if whole == 0 {
        "-".into()
    } else {
        format!("{:.1}%", 100.0 * part as f64 / whole as f64)
    }
}

fn stats_cell(e: &Option<ErrorStats>) -> String {
    match e {
        Some(e) => format!("{:.4} / {:.4} / {:.4} / {:.4}", e.mean, e.median, e.p95, e.max),
        None => format!("{:^33}", "-"),
    }
}

fn summary_row(label: &str, s: &Summary) -> String {
    format!(
        "{label:<18} {:>9} {:>7} {:>7}  {}  {}  {}  {:>6} {:>6} {:>4}\n",
        format!("{}/{}", s.solvable_fixed, s.solvable),
        format!("{}/{}", s.high_gdop_right, s.high_gdop),
        format!("{}/{}", s.false_fixes, s.expected_none),
        stats_cell(&s.error_3d),
        stats_cell(&s.error_horizontal),
        stats_cell(&s.error_vertical),
        percent(s.inside_horizontal_95, s.scored_fixes),
        percent(s.inside_vertical_95, s.scored_fixes),
        s.wrong_and_good,
    )
}

/// The scores as a text table: overall, then per group; with `list`, first one line per recording.
pub fn format_scores(scores: &Scores, list: bool) -> String {
    let mut out = String::new();
    if list {
        out += "file                 status     reason_code          judgement           3D (m)  XY (m)  Z (m)   XY95 (m) Z95 (m)\n";
        for r in &scores.recordings {
            let cell = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.4}"));
            out += &format!(
                "{:<20} {:<10} {:<20} {:<18} {:>7} {:>7} {:>7} {:>7} {:>7}\n",
                r.file,
                serde_json::to_value(r.status).map_or(String::new(), |v| v.as_str().unwrap_or("").to_string()),
                r.reason_code.unwrap_or("-"),
                r.judgement.name(),
                cell(r.errors.map(|e| e.error_3d)),
                cell(r.errors.map(|e| e.horizontal)),
                cell(r.errors.map(|e| e.vertical)),
                cell(r.reported.map(|f| f.horizontal_95_m)),
                cell(r.reported.map(|f| f.vertical_95_m)),
            );
        }
        out += "\n";
    }
    out += &format!(
        "{:<18} {:>9} {:>7} {:>7}  {:^33}  {:^33}  {:^33}  {:>13} {:>4}\n",
        "group",
        "fixes",
        "gdop>20",
        "false",
        "3D mean/median/p95/max (m)",
        "XY mean/median/p95/max (m)",
        "Z mean/median/p95/max (m)",
        "in 95% XY / Z",
        "wrong+good"
    );
    out += &summary_row("all", &scores.all);
    let mut last_column = "";
    for (column, value, summary) in &scores.groups {
        if *column != last_column {
            out += "\n";
            last_column = column;
        }
        out += &summary_row(&format!("{column}={value}"), summary);
    }
    out += &format!(
        "\nfixes: over the solvable (expected fix, true GDOP <= {SOLVABLE_GDOP}); gdop>20: a fix or a GDOP refusal \
         where the true GDOP is higher; false: fixes over no_fix + no_signal; errors and the reported 95 % \
         coverage over every fix with a true position; wrong+good: 3D error > {WRONG_ERROR_M} m and > \
         {WRONG_ERROR_RATIO} x hypot(XY95, Z95)\n"
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(file: &str, expected: Expected, gdop: Option<f64>) -> Truth {
        Truth {
            file: file.into(),
            config: "g.json".into(),
            pos: (expected != Expected::NoSignal).then_some([0.0, 0.0, 1.0]),
            expected,
            kind: Some("core".into()),
            snr_db: Some(20.0),
            ppm: None,
            format: None,
            gdop,
        }
    }

    fn fix_at(position_m: [f64; 3], h95: f64, v95: f64) -> Located {
        Located {
            status: Status::Fix,
            reason_code: None,
            fix: Some(ReportedFix {
                position_m,
                horizontal_95_m: h95,
                vertical_95_m: v95,
            }),
            refits: RefitCounts::default(),
        }
    }

    fn refused(code: &'static str) -> Located {
        Located {
            status: Status::Rejected,
            reason_code: Some(code),
            fix: None,
            refits: RefitCounts::default(),
        }
    }

    #[test]
    fn solvable_stops_at_gdop_20() {
        let truths = [
            truth("a", Expected::Fix, Some(20.0)),
            truth("b", Expected::Fix, Some(20.1)),
            truth("c", Expected::Fix, Some(20.1)),
            truth("d", Expected::Fix, Some(20.1)),
            truth("e", Expected::Fix, None),
        ];
        let located = [
            refused("gdop"),
            refused("gdop"),
            fix_at([0.0, 0.0, 1.0], 0.1, 0.1),
            refused("too_few_speakers"),
            refused("gdop"),
        ];
        let s = score(&truths, &located);
        assert_eq!((s.all.solvable, s.all.solvable_fixed), (1, 0));
        assert_eq!((s.all.high_gdop, s.all.high_gdop_right), (4, 3));
        let judged: Vec<Judgement> = s.recordings.iter().map(|r| r.judgement).collect();
        assert_eq!(
            judged,
            [
                Judgement::Lost,
                Judgement::RefusedHighGdop,
                Judgement::Right,
                Judgement::LostHighGdop,
                Judgement::RefusedHighGdop
            ]
        );
    }

    #[test]
    fn coverage_counts_errors_inside_the_reported_radius() {
        let truths = [
            truth("a", Expected::Fix, Some(5.0)),
            truth("b", Expected::Fix, Some(5.0)),
            truth("c", Expected::Fix, Some(5.0)),
            truth("d", Expected::Fix, Some(5.0)),
        ];
        // True position (0, 0, 1): errors 3 cm across, 2 cm up (a, b); 6 cm across (c); on the
        // boundary of both (d), which counts as inside.
        let located = [
            fix_at([0.03, 0.0, 1.02], 0.05, 0.05),
            fix_at([0.0, 0.03, 0.98], 0.02, 0.01),
            fix_at([0.06, 0.0, 1.0], 0.05, 0.05),
            fix_at([0.0, 0.05, 1.5], 0.05, 0.5),
        ];
        let s = score(&truths, &located).all;
        assert_eq!(s.scored_fixes, 4);
        assert_eq!((s.inside_horizontal_95, s.inside_vertical_95), (2, 3));
        assert_eq!((s.solvable, s.solvable_fixed, s.wrong_and_good), (4, 4, 0));
        let e = s.error_horizontal.unwrap();
        assert!((e.max - 0.06).abs() < 1e-12 && (e.median - 0.05).abs() < 1e-12, "{e:?}");
    }

    #[test]
    fn a_far_fix_with_a_small_radius_is_wrong_and_presented_as_good() {
        let truths = [
            truth("near", Expected::Fix, Some(5.0)),
            truth("far-honest", Expected::Fix, Some(5.0)),
            truth("far-small", Expected::Fix, Some(5.0)),
        ];
        // 9 cm off with a tiny radius: under 10 cm, not counted. 30 cm off with a radius whose
        // hypot is 0.108 (limit 0.32): honest. 30 cm with 0.05 (limit 0.15): wrong and good.
        let located = [
            fix_at([0.09, 0.0, 1.0], 0.001, 0.001),
            fix_at([0.3, 0.0, 1.0], 0.06, 0.09),
            fix_at([0.3, 0.0, 1.0], 0.03, 0.04),
        ];
        let s = score(&truths, &located);
        assert_eq!(s.all.wrong_and_good, 1);
        assert_eq!(s.recordings[2].judgement, Judgement::WrongAndGood);
        assert_eq!(s.recordings[1].judgement, Judgement::Right);
    }

    #[test]
    fn false_fixes_count_over_no_fix_and_no_signal() {
        let truths = [
            truth("quiet", Expected::NoSignal, None),
            truth("unplugged", Expected::NoFix, Some(3.0)),
            truth("unplugged-refused", Expected::NoFix, Some(3.0)),
        ];
        let nothing = Located {
            status: Status::NoSignal,
            reason_code: Some("no_chirp"),
            fix: None,
            refits: RefitCounts::default(),
        };
        let located = [nothing, fix_at([1.0, 0.0, 1.0], 0.01, 0.01), refused("residual")];
        let s = score(&truths, &located);
        assert_eq!((s.all.expected_none, s.all.false_fixes, s.all.solvable), (3, 1, 0));
        assert_eq!(s.recordings[1].judgement, Judgement::FalseFix);
        // Its error is measured (it has a true position) and it counts as wrong and good too.
        assert_eq!((s.all.scored_fixes, s.all.wrong_and_good), (1, 1));
    }

    #[test]
    fn groups_follow_each_present_column_numbers_in_numeric_order() {
        let mut truths = vec![
            truth("a", Expected::Fix, Some(5.0)),
            truth("b", Expected::Fix, Some(5.0)),
            truth("c", Expected::Fix, Some(5.0)),
        ];
        truths[0].snr_db = Some(40.0);
        truths[1].snr_db = Some(3.0);
        truths[2].snr_db = None;
        truths[2].kind = Some("washout".into());
        let located = vec![fix_at([0.0, 0.0, 1.0], 0.1, 0.1), refused("gdop"), refused("gdop")];
        let s = score(&truths, &located);
        let labels: Vec<String> = s.groups.iter().map(|(c, v, _)| format!("{c}={v}")).collect();
        assert_eq!(
            labels,
            ["kind=core", "kind=washout", "snr_db=3", "snr_db=40", "snr_db=-"]
        );
        assert_eq!(s.groups[3].2.solvable_fixed, 1);
        assert_eq!(s.groups[0].2.solvable, 2);
    }
}
