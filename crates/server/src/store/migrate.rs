//! The migration from schema 1 (one row a tick, experiments only) to chunks.
//!
//! Key decision: nothing recorded is dropped or approximated. Schema 1 kept no
//! detector checkpoints, so a migrated experiment's ticks become *raw* chunks that
//! store their outputs as they were recorded; each experiment gets a segment of its
//! own whose tick 0 is placed so that its ticks fall at `started_ms + t_s` (schema 1
//! kept no instant per tick). It runs in one transaction: a migration cut short
//! leaves schema 1 as it was.

use std::path::Path;

use rusqlite::{Connection, params};

use crate::model::SampleRow;

use super::chunk::{CHUNK_S, Open, SegmentInfo, ticks_per};
use super::error::{StoreError, err};

const WHAT: &str = "migrating the recording from schema 1";

/// Moves every schema-1 sample row into chunks and drops the old table.
pub(super) fn from_v1(conn: &Connection, path: &Path) -> Result<(), StoreError> {
    let exists: bool = conn
        .query_row(
            "SELECT count(*) > 0 FROM sqlite_master WHERE type = 'table' AND name = 'samples'",
            [],
            |r| r.get(0),
        )
        .map_err(err(path, WHAT))?;
    if !exists {
        return Ok(());
    }
    let tx = conn.unchecked_transaction().map_err(err(path, WHAT))?;
    let experiments: Vec<(i64, Option<i64>, i64, String)> = {
        let mut stmt = tx
            .prepare(
                "SELECT e.id, e.started_ms, e.created_ms, e.provenance FROM experiments e
                 WHERE EXISTS (SELECT 1 FROM samples s WHERE s.experiment_id = e.id)
                 ORDER BY e.id",
            )
            .map_err(err(path, WHAT))?;
        stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
            .map_err(err(path, WHAT))?
            .collect::<Result<_, _>>()
            .map_err(err(path, WHAT))?
    };
    let mut moved = 0u64;
    for (id, started_ms, created_ms, provenance) in experiments {
        let prov: serde_json::Value = serde_json::from_str(&provenance).unwrap_or_default();
        let period_s = prov
            .pointer("/config/loop/period_s")
            .and_then(serde_json::Value::as_f64)
            .filter(|p| p.is_finite() && *p > 0.0)
            .unwrap_or(0.005);
        let rows = read_rows(&tx, id).map_err(err(path, WHAT))?;
        let Some(first) = rows.first() else { continue };
        let start_ms = started_ms.unwrap_or(created_ms) as f64;
        let origin_unix_ms = start_ms - first.loop_tick as f64 * period_s * 1000.0;
        tx.execute(
            "INSERT INTO segments (origin_unix_ms, period_s, first_tick, design, provenance)
             VALUES (?1, ?2, ?3, NULL, ?4)",
            params![
                origin_unix_ms,
                period_s,
                first.loop_tick as i64,
                serde_json::json!({"migrated_from_schema": 1, "experiment_id": id, "experiment": prov})
                    .to_string()
            ],
        )
        .map_err(err(path, WHAT))?;
        let seg = SegmentInfo {
            id: tx.last_insert_rowid(),
            started_unix_ms: origin_unix_ms,
            period_s,
            design: None,
        };
        let most = ticks_per(period_s, CHUNK_S);
        // Runs of consecutive loop ticks, at most a chunk each.
        let mut begin = 0;
        for i in 1..=rows.len() {
            let ends = i == rows.len()
                || rows[i].loop_tick != rows[i - 1].loop_tick + 1
                || i - begin >= most;
            if ends {
                let e = Open::from_rows(&seg, Some(id), &rows[begin..i]).encode();
                super::recorder::insert_chunk(&tx, &e).map_err(err(path, WHAT))?;
                moved += (i - begin) as u64;
                begin = i;
            }
        }
    }
    tx.execute_batch("DROP TABLE samples")
        .map_err(err(path, WHAT))?;
    tx.commit().map_err(err(path, WHAT))?;
    tracing::info!(
        "{}: moved {moved} recorded samples from schema 1 into chunks",
        path.display()
    );
    Ok(())
}

fn read_rows(conn: &Connection, id: i64) -> rusqlite::Result<Vec<SampleRow>> {
    let nan = |v: Option<f64>| v.unwrap_or(f64::NAN);
    let mut stmt = conn.prepare(
        "SELECT tick, loop_tick, t_s, u_v, y, y_hat, r, alarm, late, fault_active,
                sensor_offset, sensor_disconnected, actuator_offset, actuator_disconnected
         FROM samples WHERE experiment_id = ?1 ORDER BY tick",
    )?;
    stmt.query_map([id], |r| {
        Ok(SampleRow {
            tick: r.get::<_, i64>(0)? as u64,
            loop_tick: r.get::<_, i64>(1)? as u64,
            t_s: r.get(2)?,
            u_v: nan(r.get(3)?),
            y: nan(r.get(4)?),
            y_hat: nan(r.get(5)?),
            r: nan(r.get(6)?),
            alarm: r.get(7)?,
            late: r.get(8)?,
            fault_active: r.get(9)?,
            sensor_offset: r.get(10)?,
            sensor_disconnected: r.get(11)?,
            actuator_offset: r.get(12)?,
            actuator_disconnected: r.get(13)?,
        })
    })?
    .collect()
}
