//! Unit tests of the framing and the decoders.
use super::framing::RecordParser;
use super::*;
use causalnav_core::estimate::{ActionSpec, DimKind, FeatureDim, Schema, StateDim};

fn schema() -> Schema {
    Schema {
        state: vec![
            StateDim {
                name: "x".into(),
                kind: DimKind::Linear,
            },
            StateDim {
                name: "h".into(),
                kind: DimKind::Angle,
            },
        ],
        features: vec![FeatureDim::logged("friction")],
        action_params: vec!["v".into()],
        actions: vec![
            ActionSpec {
                name: "slow".into(),
                params: vec![1.0],
            },
            ActionSpec {
                name: "fast".into(),
                params: vec![5.0],
            },
        ],
        pose: None,
        map: None,
    }
}

/// Feed `body` in frames of `step` bytes and collect transitions or the first error.
fn parse_all(
    format: UploadFormat,
    body: &str,
    step: usize,
) -> Result<Vec<Transition>, IngestError> {
    let s = schema();
    let mut p = RecordParser::new(format, &s);
    let mut out = Vec::new();
    // As the ingest loop does: each decoded row is then validated.
    let mut take = |p: &RecordParser, mut t: Transition| -> Result<(), IngestError> {
        super::complete_and_validate(&s, None, p.rows, &mut t)?;
        out.push(t);
        Ok(())
    };
    for frame in body.as_bytes().chunks(step.max(1)) {
        p.feed(frame);
        while let Some(t) = p.next_transition()? {
            take(&p, t)?;
        }
    }
    p.end();
    while let Some(t) = p.next_transition()? {
        take(&p, t)?;
    }
    Ok(out)
}

fn row_err(r: Result<Vec<Transition>, IngestError>) -> RowError {
    match r {
        Err(IngestError::Row(e)) => e,
        other => panic!("expected a row error, got {other:?}"),
    }
}

const LINE1: &str = r#"{"episode":"e1","t":0,"state":[0.0,0.5],"feature":[0.9],"action":"fast","next_state":[1.0,0.6],"propensity":0.5}"#;
const LINE2: &str = r#"{"episode":7,"t":1,"state":[1.0,0.6],"feature":[0.9],"action":0,"next_state":[1.5,0.7],"propensity":0.25}"#;

#[test]
fn ndjson_rows_parse_the_same_whatever_the_framing() {
    let body = format!("{LINE1}\n\n{LINE2}");
    for step in [1, 7, 64, 10_000] {
        let rows = parse_all(UploadFormat::Ndjson, &body, step).unwrap();
        assert_eq!(rows.len(), 2, "step {step}");
        assert_eq!(rows[0].action, 1);
        assert_eq!(rows[1].episode, "7");
        assert_eq!(rows[1].propensity, Some(0.25));
        assert_eq!(rows[1].next_state, vec![1.5, 0.7]);
    }
}

#[test]
fn json_array_and_csv_give_the_same_transitions_as_ndjson() {
    let nd = parse_all(UploadFormat::Ndjson, &format!("{LINE1}\n{LINE2}\n"), 5).unwrap();
    let arr = parse_all(
        UploadFormat::JsonArray,
        &format!(" [ {LINE1} ,\n {LINE2} ] \n"),
        3,
    )
    .unwrap();
    let csv = "episode,t,x,h,friction,action,next_x,next_h,propensity\r\n\
               e1,0,0.0,0.5,0.9,fast,1.0,0.6,0.5\r\n\
               \"7\",1,1.0,0.6,0.9,0,1.5,0.7,0.25\r\n";
    let csv = parse_all(UploadFormat::Csv, csv, 4).unwrap();
    assert_eq!(nd, arr);
    assert_eq!(nd, csv);
}

/// `LINE1` with spaces after its `{`, `len` bytes in all.
fn padded_line(len: usize) -> String {
    format!("{{{}{}", " ".repeat(len - LINE1.len()), &LINE1[1..])
}

#[test]
fn the_record_limit_is_exact_whatever_the_framing() {
    let csv_header = "episode,t,x,h,friction,action,next_x,next_h\n";
    let csv_tail = ",0,0.0,0.5,0.9,fast,1.0,0.6";
    for len in [MAX_RECORD_BYTES, MAX_RECORD_BYTES + 1] {
        let episode = "e".repeat(len - csv_tail.len());
        let bodies = [
            (
                UploadFormat::Ndjson,
                format!("{LINE2}\n{}\n{LINE2}\n", padded_line(len)),
            ),
            (
                UploadFormat::JsonArray,
                format!("[{LINE2},{},{LINE2}]", padded_line(len)),
            ),
            (
                UploadFormat::Csv,
                format!("{csv_header}{episode}{csv_tail}\n"),
            ),
        ];
        for (format, body) in &bodies {
            // Whole, in network-sized frames, and in frames that split the record oddly.
            for step in [body.len(), 65_536, 4_099] {
                let got = parse_all(*format, body, step);
                if len == MAX_RECORD_BYTES {
                    assert!(got.is_ok(), "{format:?}, step {step}: {got:?}");
                } else {
                    let e = row_err(got);
                    assert_eq!(e.row, 2 - usize::from(*format == UploadFormat::Csv));
                    assert!(
                        matches!(e.reason, RowReason::RecordTooLong { limit } if limit == MAX_RECORD_BYTES),
                        "{format:?}, step {step}: {e:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn an_empty_json_array_has_no_rows() {
    assert!(parse_all(UploadFormat::JsonArray, "[ ]", 1)
        .unwrap()
        .is_empty());
}

#[test]
fn an_unknown_field_is_named_even_when_its_value_is_nested() {
    let extra = LINE2.replace('}', r#","extra":{"a":[1,2]}}"#);
    for step in [1, 5, 10_000] {
        let e = row_err(parse_all(
            UploadFormat::Ndjson,
            &format!("{LINE1}\n{extra}\n"),
            step,
        ));
        assert_eq!((e.row, e.column.as_str()), (2, "extra"), "step {step}");
        assert_eq!(e.reason, RowReason::UnknownField);
    }
}

#[test]
fn bad_rows_name_row_column_and_reason() {
    let bad_number = LINE2.replace("[1.5,0.7]", "[1.5,\"abc\"]");
    let e = row_err(parse_all(
        UploadFormat::Ndjson,
        &format!("{LINE1}\n{bad_number}\n"),
        9,
    ));
    assert_eq!((e.row, e.column.as_str()), (2, "next_state"));
    assert!(matches!(e.reason, RowReason::BadNumber { .. }), "{e}");

    let bare_nan = LINE1.replace("[0.0,0.5]", "[NaN,0.5]");
    let e = row_err(parse_all(UploadFormat::Ndjson, &bare_nan, 100));
    assert_eq!((e.row, e.column.as_str()), (1, "state"));
    assert_eq!(
        e.reason,
        RowReason::NonFinite {
            value: "NaN".into()
        }
    );

    let string_nan = LINE1.replace("[0.9]", "[\"NaN\"]");
    let e = row_err(parse_all(UploadFormat::Ndjson, &string_nan, 100));
    assert_eq!((e.row, e.column.as_str()), (1, "friction"));
    assert!(matches!(e.reason, RowReason::NonFinite { .. }));

    let wrong_dim = LINE2.replace("[1.0,0.6]", "[1.0]");
    let e = row_err(parse_all(
        UploadFormat::Ndjson,
        &format!("{LINE1}\n{wrong_dim}"),
        100,
    ));
    assert_eq!((e.row, e.column.as_str()), (2, "state"));
    assert_eq!(
        e.reason,
        RowReason::WrongDimension {
            expected: 2,
            got: 1
        }
    );

    for action in ["\"turbo\"", "2", "-1"] {
        let unknown = LINE1.replace("\"fast\"", action);
        let e = row_err(parse_all(UploadFormat::Ndjson, &unknown, 100));
        assert_eq!((e.row, e.column.as_str()), (1, "action"));
        assert!(matches!(e.reason, RowReason::UnknownAction { .. }), "{e}");
    }

    let bad_prop = LINE1.replace("0.5}", "1.5}");
    let e = row_err(parse_all(UploadFormat::Ndjson, &bad_prop, 100));
    assert_eq!(e.column, "propensity");
    assert_eq!(e.reason, RowReason::BadPropensity { value: 1.5 });

    let truncated = &LINE2[..40];
    let e = row_err(parse_all(
        UploadFormat::Ndjson,
        &format!("{LINE1}\n{truncated}"),
        100,
    ));
    assert_eq!(e.row, 2);
    assert!(matches!(e.reason, RowReason::Truncated { .. }), "{e}");

    let missing = LINE1.replace("\"t\":0,", "");
    let e = row_err(parse_all(UploadFormat::Ndjson, &missing, 100));
    assert_eq!((e.column.as_str(), &e.reason), ("t", &RowReason::Missing));
}

#[test]
fn csv_errors_name_header_columns() {
    let head = "episode,t,x,h,friction,action,next_x,next_h\n";
    let e = row_err(parse_all(
        UploadFormat::Csv,
        &format!("{head}e,0,1,2,0.5,slow,1,2\ne,1,1,oops,0.5,slow,1,2\n"),
        3,
    ));
    assert_eq!((e.row, e.column.as_str()), (2, "h"));
    assert!(matches!(e.reason, RowReason::BadNumber { .. }));

    let e = row_err(parse_all(
        UploadFormat::Csv,
        &format!("{head}e,0,1,2,nan,slow,1,2\n"),
        100,
    ));
    assert_eq!((e.row, e.column.as_str()), (1, "friction"));
    assert!(matches!(e.reason, RowReason::NonFinite { .. }));

    let e = row_err(parse_all(
        UploadFormat::Csv,
        &format!("{head}e,0,1,2,0.5,slow"),
        100,
    ));
    assert_eq!((e.row, e.column.as_str()), (1, "next_x"));
    assert!(matches!(e.reason, RowReason::Truncated { .. }));

    match parse_all(
        UploadFormat::Csv,
        "episode,t,x,h,action,next_x,next_h\n",
        100,
    ) {
        Err(IngestError::Header { column, .. }) => assert_eq!(column, "friction"),
        other => panic!("expected a header error, got {other:?}"),
    }
}

#[test]
fn an_unclosed_json_array_is_truncated() {
    let e = row_err(parse_all(
        UploadFormat::JsonArray,
        &format!("[{LINE1},"),
        100,
    ));
    assert_eq!(e.row, 2);
    assert!(matches!(e.reason, RowReason::Truncated { .. }));
    let e = row_err(parse_all(
        UploadFormat::JsonArray,
        &format!("[{LINE1},{}", &LINE2[..30]),
        100,
    ));
    assert_eq!(e.row, 2);
    assert!(matches!(e.reason, RowReason::Truncated { .. }));
}

#[test]
fn content_types_map_to_formats() {
    assert_eq!(
        UploadFormat::from_content_type(Some("application/x-ndjson; charset=utf-8")).unwrap(),
        UploadFormat::Ndjson
    );
    assert_eq!(
        UploadFormat::from_content_type(Some("text/csv")).unwrap(),
        UploadFormat::Csv
    );
    assert!(matches!(
        UploadFormat::from_content_type(Some("text/plain")),
        Err(IngestError::UnsupportedMediaType { .. })
    ));
}

/// `decode_body` refuses what `ingest` refuses: a row that breaks a rule of §2 is a row error
/// there too, not a transition handed to the caller.
#[test]
fn decode_body_applies_the_row_checks() {
    let s = schema();
    let nan = LINE1.replace("\"feature\":[0.9]", "\"feature\":[NaN]");
    let short = LINE1.replace("\"state\":[0.0,0.5]", "\"state\":[0.0]");
    for (body, column) in [(nan, "feature"), (short, "state")] {
        match super::decode_body(UploadFormat::Ndjson, &s, [body.as_bytes()]) {
            Err(IngestError::Row(e)) => {
                assert_eq!((e.row, e.column.as_str()), (1, column), "{body}")
            }
            other => panic!("expected a row error for {body}, got {other:?}"),
        }
    }
    assert_eq!(
        super::decode_body(UploadFormat::Ndjson, &s, [LINE1.as_bytes()])
            .unwrap()
            .len(),
        1
    );
}
