//! The shard rule of every batch command (`score --shard I/N`, `phenotype --rows --shard
//! I/N`) and what their merges check.
//!
//! A unit (a frame for `score`, a row for `phenotype`) belongs to shard `fnv1a64(key) mod N`,
//! where `key` is the unit's key (a frame's path relative to the source root, `/`-separated;
//! a row's folder name) and `fnv1a64` is 64-bit FNV-1a over the key's UTF-8 bytes (offset
//! basis `0xcbf29ce484222325`, prime `0x100000001b3`; the `fnv` crate). A unit's shard
//! depends on its key alone, so adding units to the source never moves one that is already
//! done to another shard.
//!
//! Each shard writes a `shard.json` into its output folder when it starts; the command's
//! own type says what else it records, this module only its `shard` field.

use std::fmt;
use std::hash::Hasher;
use std::path::Path;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::score::journal::write_atomic;

/// The name of a shard's description in its output folder.
pub const SHARD_FILE: &str = "shard.json";

/// Shard `index` of `count` (`--shard I/N`, `0 <= I < N`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This shard, from 0.
    pub index: u64,
    /// How many shards the source is split into.
    pub count: u64,
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || format!("'{s}' is not a shard: expected I/N with 0 <= I < N, e.g. 0/3");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: u64 = i.trim().parse().map_err(|_| bad())?;
        let count: u64 = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// 64-bit FNV-1a of the key's bytes: fixed and documented, unlike std's seeded SipHash.
pub fn key_hash(key: &str) -> u64 {
    let mut h = fnv::FnvHasher::default();
    h.write(key.as_bytes());
    h.finish()
}

impl Shard {
    /// Whether the unit with this key belongs to this shard.
    pub fn holds(&self, key: &str) -> bool {
        key_hash(key) % self.count == self.index
    }
}

/// The one field of any `shard.json` this module reads.
#[derive(Deserialize)]
struct Claimed {
    shard: Shard,
}

/// Writes `info` as `shard.json` into the shard's output folder; a folder holding another
/// shard is refused (resuming must use the same `--shard`).
pub fn write_info<T: Serialize>(out: &Path, shard: Shard, info: &T) -> anyhow::Result<()> {
    let path = out.join(SHARD_FILE);
    if let Ok(text) = std::fs::read(&path)
        && let Ok(old) = serde_json::from_slice::<Claimed>(&text)
        && old.shard != shard
    {
        anyhow::bail!(
            "{} holds shard {}, not {shard}: give each shard its own --out",
            out.display(),
            old.shard
        );
    }
    write_atomic(&path, &serde_json::to_vec_pretty(info)?)
}

/// The shards given to a merge are each of `0..N` once, of one `N`.
pub fn check_all(shards: &[Shard]) -> anyhow::Result<()> {
    let first = shards.first().copied().ok_or_else(|| anyhow::anyhow!("no shard folders given"))?;
    if let Some(other) = shards.iter().find(|s| s.count != first.count) {
        anyhow::bail!("shards {first} and {other} split the source differently");
    }
    let mut indices: Vec<u64> = shards.iter().map(|s| s.index).collect();
    indices.sort_unstable();
    if indices != (0..first.count).collect::<Vec<_>>() {
        anyhow::bail!("merge needs each of the shards 0..{} once; got {indices:?}", first.count);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_the_published_vectors() {
        // FNV-1a 64 test vectors (Fowler–Noll–Vo reference).
        assert_eq!(key_hash(""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(key_hash("a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(key_hash("foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn shards_parse_and_partition() {
        assert_eq!("2/3".parse::<Shard>(), Ok(Shard { index: 2, count: 3 }));
        for bad in ["3/3", "1/0", "x/2", "1", "-1/2"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
        let shards: Vec<Shard> = (0..3).map(|index| Shard { index, count: 3 }).collect();
        let keys: Vec<String> = (0..300).map(|i| format!("rgb/f{i}.png")).collect();
        let mut sizes = [0usize; 3];
        for k in &keys {
            let owners: Vec<&Shard> = shards.iter().filter(|s| s.holds(k)).collect();
            assert_eq!(owners.len(), 1, "{k}");
            sizes[owners[0].index as usize] += 1;
        }
        assert!(sizes.iter().all(|&n| n > 70), "{sizes:?}");
    }

    #[test]
    fn a_merge_needs_every_shard_once() {
        let s = |index, count| Shard { index, count };
        assert!(check_all(&[s(1, 3), s(0, 3), s(2, 3)]).is_ok());
        assert!(check_all(&[s(0, 3), s(2, 3)]).is_err());
        assert!(check_all(&[s(0, 2), s(0, 2), s(1, 2)]).is_err());
        assert!(check_all(&[s(0, 2), s(1, 3)]).is_err());
        assert!(check_all(&[]).is_err());
    }

    #[test]
    fn a_folder_of_another_shard_is_refused() {
        let dir = std::env::temp_dir().join(format!("cutpose-shard-claim-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let (a, b) = (Shard { index: 0, count: 2 }, Shard { index: 1, count: 2 });
        write_info(&dir, a, &serde_json::json!({"shard": a, "rows": 3})).expect("first claim");
        write_info(&dir, a, &serde_json::json!({"shard": a, "rows": 4})).expect("the same shard resumes");
        let err = write_info(&dir, b, &serde_json::json!({"shard": b})).expect_err("another shard");
        assert!(err.to_string().contains("holds shard 0/2"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
