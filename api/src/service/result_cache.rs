//! The parsed results of completed studies, so that the result endpoints do not parse the
//! stored document on every request.
//!
//! A completed study's result never changes while the study exists, so one parse serves
//! every later request: the entry holds the stored bytes, their top-level fields, the typed
//! parts the CSV tables and traces read, and each rendered answer (JSON part or CSV table)
//! once it was asked for. Entries are keyed by study id *and* creation time (an id may be
//! reused after a deletion), dropped when the study is deleted here, and the cache holds at
//! most [`CAPACITY`] studies, least recently used first out — so its memory is bounded by a
//! few result documents.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex};

use axum::body::Bytes;
use serde_json::{Map, Value};
use sha2::{Digest, Sha256};

use super::results::ResultParts;

/// Studies whose parsed result is kept.
pub(crate) const CAPACITY: usize = 4;

/// Which study (and which incarnation of its id) an entry is for.
type Key = (i64, i64);

/// One stored result, parsed once.
pub(crate) struct ParsedResult {
    /// The stored document, byte for byte.
    pub json: Bytes,
    /// A digest of `json`: the base of every ETag of this result's parts.
    pub tag: String,
    /// The document's top-level fields.
    pub top: Map<String, Value>,
    /// The typed parts, or why they do not read.
    pub parts: Result<ResultParts, String>,
    /// Answers rendered so far, by what was asked for (a fixed, small set of names).
    rendered: Mutex<HashMap<String, Bytes>>,
}

impl ParsedResult {
    /// Parse `json` (CPU work: call it off the async threads).
    pub fn parse(json: String) -> Result<Self, String> {
        let top: Map<String, Value> =
            serde_json::from_str(&json).map_err(|e| format!("the stored result does not parse: {e}"))?;
        let parts =
            serde_json::from_str::<ResultParts>(&json).map_err(|e| format!("the stored result does not parse: {e}"));
        let digest = Sha256::digest(json.as_bytes());
        let tag = digest[..12].iter().map(|b| format!("{b:02x}")).collect();
        Ok(Self { json: Bytes::from(json), tag, top, parts, rendered: Mutex::new(HashMap::new()) })
    }

    /// The answer named `name`, rendered by `render` the first time only.
    pub fn rendered(&self, name: &str, render: impl FnOnce(&Self) -> Result<Vec<u8>, String>) -> Result<Bytes, String> {
        if let Some(b) = self.rendered.lock().unwrap_or_else(|e| e.into_inner()).get(name) {
            return Ok(b.clone());
        }
        let bytes = Bytes::from(render(self)?);
        self.rendered.lock().unwrap_or_else(|e| e.into_inner()).insert(name.to_string(), bytes.clone());
        Ok(bytes)
    }
}

/// The cache (one per service).
#[derive(Default)]
pub struct ResultCache {
    entries: Mutex<VecDeque<(Key, Arc<ParsedResult>)>>,
}

impl ResultCache {
    /// The entry of study `id` created at `created_at`, marked most recently used.
    pub(crate) fn get(&self, id: i64, created_at: i64) -> Option<Arc<ParsedResult>> {
        let mut entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        let i = entries.iter().position(|(k, _)| *k == (id, created_at))?;
        let entry = entries.remove(i)?;
        let parsed = Arc::clone(&entry.1);
        entries.push_back(entry);
        Some(parsed)
    }

    pub(crate) fn insert(&self, id: i64, created_at: i64, parsed: Arc<ParsedResult>) {
        let mut entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        entries.retain(|(k, _)| k.0 != id);
        entries.push_back(((id, created_at), parsed));
        while entries.len() > CAPACITY {
            entries.pop_front();
        }
    }

    /// Forget study `id` (deleted).
    pub(crate) fn forget(&self, id: i64) {
        self.entries.lock().unwrap_or_else(|e| e.into_inner()).retain(|(k, _)| k.0 != id);
    }

    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.entries.lock().unwrap_or_else(|e| e.into_inner()).len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parsed(text: &str) -> Arc<ParsedResult> {
        Arc::new(ParsedResult::parse(text.to_string()).expect("an object parses"))
    }

    #[test]
    fn keeps_at_most_capacity_least_recently_used_out() {
        let cache = ResultCache::default();
        for id in 0..CAPACITY as i64 {
            cache.insert(id, 1, parsed("{}"));
        }
        assert!(cache.get(0, 1).is_some(), "0 is now the most recently used");
        cache.insert(99, 1, parsed("{}"));
        assert_eq!(cache.len(), CAPACITY);
        assert!(cache.get(1, 1).is_none(), "1 was the least recently used");
        assert!(cache.get(0, 1).is_some());
        assert!(cache.get(99, 2).is_none(), "another incarnation of id 99 is another study");
        cache.forget(99);
        assert!(cache.get(99, 1).is_none());
    }

    #[test]
    fn renders_once_and_tags_by_content() {
        let a = parsed(r#"{"x": 1}"#);
        let mut calls = 0;
        for _ in 0..3 {
            let out = a.rendered("x", |_| {
                calls += 1;
                Ok(b"1".to_vec())
            });
            assert_eq!(out.unwrap(), Bytes::from_static(b"1"));
        }
        assert_eq!(calls, 1);
        assert_eq!(a.tag, parsed(r#"{"x": 1}"#).tag);
        assert_ne!(a.tag, parsed(r#"{"x": 2}"#).tag);
        assert!(ParsedResult::parse("[1]".to_string()).is_err(), "a result is an object");
    }
}
