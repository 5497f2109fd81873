//! Whether the server's conditional writes hold, and how florarch keeps writers apart where
//! they do not.
//!
//! Writers are kept apart by objects created put-if-absent (`If-None-Match: *`): the claim
//! of the next version, the Delta commits, the archive log entry. On S3 (and moto started
//! atomic) exactly one of several concurrent creates of a key succeeds, and a create of an
//! existing key is refused. Servers labs self-host may not hold that: some check the
//! condition when a request arrives and store the object when it ends (several concurrent
//! creates then succeed: racy), and Garage 2.5.0 ignores the condition altogether (a create
//! of an existing object replaces it). A writer believing its claim or commit made would
//! then lose it to another without a word.
//!
//! So `init` of an archive in a bucket first probes the server — a create made twice in turn
//! (is the second refused?), then `ROUNDS` rounds of `WRITERS` concurrent creates of one new
//! key (does each have one winner?) — and records what it found in the archive's marker.
//! Where creates are not atomic, florarch makes each one itself as a check and a settle: the
//! object is looked for first (one that exists is refused, unless it holds this create's own
//! bytes), then put, then read back after [`settle`]; only a create whose own bytes are
//! still there counts. Of creates that overlap, each looked before any was stored, so all
//! were stored within the settle of the first (a create's look-to-store time is far shorter
//! than it: a few KB on a network) and all read back the same last-stored object: exactly one
//! counts. A create that looks after an object is stored is refused.

use super::Remote;
use crate::archive::{ArchiveError, Result};
use object_store::{ObjectStore, PutMode, PutOptions, PutPayload};
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// Rounds of concurrent creates the probe makes, and writers per round: on Garage 2.5.0
/// every round had more than one winner, so a few rounds find it.
const ROUNDS: u32 = 12;
const WRITERS: u32 = 4;

/// How long a create in a racy bucket settles before it is read back:
/// `FLORARCH_S3_SETTLE_MS`, 500 ms by default.
pub const SETTLE_VAR: &str = "FLORARCH_S3_SETTLE_MS";

pub fn settle() -> Duration {
    std::env::var(SETTLE_VAR)
        .ok()
        .and_then(|s| s.parse::<u64>().ok())
        .map_or(Duration::from_millis(500), Duration::from_millis)
}

/// What a server's creates (`If-None-Match: *`) are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConditionalWrites {
    /// One of several concurrent creates of a key succeeds, and a create of an existing key
    /// is refused (S3).
    Atomic,
    /// A create of an existing key is refused, but several concurrent ones may succeed.
    Racy,
    /// The condition is ignored: a create of an existing key replaces it (Garage 2.5.0).
    Ignored,
}

/// What the probe at `init` found, as the archive's marker records it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Probe {
    pub writes: ConditionalWrites,
    pub rounds: u32,
    pub writers: u32,
    /// Rounds with more than one winner.
    pub doubled: u32,
    pub endpoint: String,
    pub probed: String,
}

impl Remote {
    /// How this bucket's creates are to be made: as the marker records (see `pull_marker`),
    /// or as a probe finds now (an archive made before the marker recorded it).
    pub(crate) fn conditional_writes(&self) -> Result<ConditionalWrites> {
        if let Some(w) = self.conditional.get() {
            return Ok(*w);
        }
        let probe = self.probe_conditional_writes()?;
        Ok(*self.conditional.get_or_init(|| probe.writes))
    }

    /// Takes what the archive's marker records of the server (its `conditional_writes`).
    pub(super) fn take_recorded(&self, marker: &[u8]) {
        let recorded = serde_json::from_slice::<serde_json::Value>(marker)
            .ok()
            .and_then(|v| serde_json::from_value::<Probe>(v["conditional_writes"].clone()).ok());
        if let Some(p) = recorded {
            let _ = self.conditional.set(p.writes);
        }
    }

    /// Probes the server's creates under `_archive_log/.probe/<run>/` (removed after).
    pub fn probe_conditional_writes(&self) -> Result<Probe> {
        let run = uuid::Uuid::new_v4().simple().to_string();
        let rel = |name: &str| format!("_archive_log/.probe/{run}/{name}");
        let create = |rel: String, body: String| {
            let (store, key) = (self.store(), self.key(&rel));
            async move { create(&*store, &key, body.into()).await }
        };
        let twice = rel("twice");
        let first = self.run(create(twice.clone(), "first".into()));
        let second = self.run(create(twice.clone(), "second".into()));
        let mut made = vec![twice.clone()];
        let refused_twice = match (first, second) {
            (Ok(true), Ok(second_made)) => !second_made,
            (Err(e), _) | (_, Err(e)) => {
                self.remove_all(&made);
                return Err(self.err("probing conditional writes", e));
            }
            (Ok(false), _) => {
                self.remove_all(&made);
                return Err(ArchiveError::Invalid(format!(
                    "{}: a create of a new object under {} was refused as existing",
                    self.url,
                    rel("")
                )));
            }
        };
        let mut doubled = 0;
        for round in 0..ROUNDS {
            let key_rel = rel(&round.to_string());
            made.push(key_rel.clone());
            let racers: Vec<_> = (0..WRITERS)
                .map(|w| create(key_rel.clone(), format!("{w}")))
                .collect();
            let won = self.run(futures::future::join_all(racers));
            let mut winners = 0;
            for r in won {
                match r {
                    Ok(true) => winners += 1,
                    Ok(false) => {}
                    Err(e) => {
                        self.remove_all(&made);
                        return Err(self.err("probing conditional writes", e));
                    }
                }
            }
            doubled += u32::from(winners > 1);
        }
        self.remove_all(&made);
        let writes = match (refused_twice, doubled) {
            (true, 0) => ConditionalWrites::Atomic,
            (true, _) => ConditionalWrites::Racy,
            (false, _) => ConditionalWrites::Ignored,
        };
        let _ = self.conditional.set(writes);
        if writes != ConditionalWrites::Atomic {
            let what = match writes {
                ConditionalWrites::Ignored => "a create of an existing object replaced it".to_string(),
                _ => format!("in {doubled} of {ROUNDS} rounds more than one of {WRITERS} concurrent creates of one object succeeded"),
            };
            tracing::warn!(
                "{}: {what}: this server's conditional writes are not atomic; florarch checks each create and reads it back after {} ms ({SETTLE_VAR})",
                self.url,
                settle().as_millis()
            );
        }
        Ok(Probe {
            writes,
            rounds: ROUNDS,
            writers: WRITERS,
            doubled,
            endpoint: super::endpoint_in_env(),
            probed: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
        })
    }

    fn remove_all(&self, rels: &[String]) {
        for r in rels {
            self.delete_quietly(r);
        }
    }

    /// Creates `rel` holding `bytes` where the server's creates are not atomic: looks for it,
    /// puts it, and reads it back after the settle. Whether this create counts (an object
    /// holding exactly `bytes` already is this writer's own, from a request sent again).
    pub(super) fn create_settled(&self, rel: &str, bytes: bytes::Bytes) -> Result<bool> {
        if let Some(there) = self.get_bytes(rel)? {
            return Ok(there == bytes);
        }
        self.overwrite(rel, bytes.to_vec())?;
        std::thread::sleep(settle());
        let own = self.get_bytes(rel)?.is_some_and(|b| b == bytes);
        if !own {
            tracing::debug!(
                "{}: a concurrent create of {rel} was stored over this one",
                self.url
            );
        }
        Ok(own)
    }
}

/// A create (`If-None-Match: *`) of `key` holding `body`: true if the server made it, false
/// if it answered that the object exists.
pub(super) async fn create(
    store: &dyn ObjectStore,
    key: &object_store::path::Path,
    body: bytes::Bytes,
) -> std::result::Result<bool, object_store::Error> {
    let opts = PutOptions {
        mode: PutMode::Create,
        ..Default::default()
    };
    match store.put_opts(key, PutPayload::from(body), opts).await {
        Ok(_) => Ok(true),
        Err(object_store::Error::AlreadyExists { .. })
        | Err(object_store::Error::Precondition { .. }) => Ok(false),
        Err(e) => Err(e),
    }
}
