//! Fleet node keys and their g2o integer encoding.

use std::fmt;

/// Identity of a pose-graph node in the fleet: keyframe `seq` of epoch `epoch` (one odometry frame, restarted
/// when tracking is lost) of robot `robot`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeKey {
    pub robot: u32,
    pub epoch: u32,
    pub seq: u64,
}

/// A g2o id that cannot be mapped onto a [`NodeKey`], or a key that has no g2o id.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("g2o id {0} has top byte {1:#04x}, which is neither 0 (plain id) nor a letter (GTSAM Symbol key)")]
    UnknownEncoding(u64, u8),
    #[error("node {0} has no g2o id: robots 0..=51, epochs 0..=255 and sequence numbers below 2^48 have one")]
    NotEncodable(NodeKey),
}

const SEQ_BITS: u32 = 48;
const SEQ_MASK: u64 = (1 << SEQ_BITS) - 1;

impl NodeKey {
    pub const fn new(robot: u32, epoch: u32, seq: u64) -> Self {
        Self { robot, epoch, seq }
    }

    /// Maps a g2o vertex id onto a key.
    ///
    /// Plain ids (top byte zero, as in the single-robot benchmarks) are robot 0, epoch 0, `seq = id`.
    /// Multi-robot graphs from GTSAM-based tools (distributed-mapper, Kimera-RPGO) use `Symbol` keys,
    /// `char << 56 | index`: the character names the robot ('a' = 0 .. 'z' = 25, 'A' = 26 .. 'Z' = 51).
    /// The byte below it (the label of a GTSAM `LabeledSymbol`, 0 for a plain `Symbol`) is the epoch.
    pub fn from_g2o_id(id: u64) -> Result<Self, KeyError> {
        let top = (id >> 56) as u8;
        let robot = match top {
            0 => return Ok(Self::new(0, 0, id)),
            b'a'..=b'z' => u32::from(top - b'a'),
            b'A'..=b'Z' => 26 + u32::from(top - b'A'),
            _ => return Err(KeyError::UnknownEncoding(id, top)),
        };
        Ok(Self::new(robot, ((id >> SEQ_BITS) & 0xff) as u32, id & SEQ_MASK))
    }

    /// The GTSAM `(Labeled)Symbol` id of this key, the inverse of [`NodeKey::from_g2o_id`] for symbol ids.
    /// (Plain ids decode to robot 0 too; files keep their original ids, see `load::LoadedGraph`.)
    pub fn to_g2o_id(&self) -> Result<u64, KeyError> {
        let letter = match self.robot {
            r @ 0..=25 => b'a' + r as u8,
            r @ 26..=51 => b'A' + (r - 26) as u8,
            _ => return Err(KeyError::NotEncodable(*self)),
        };
        if self.epoch > 0xff || self.seq > SEQ_MASK {
            return Err(KeyError::NotEncodable(*self));
        }
        Ok(u64::from(letter) << 56 | u64::from(self.epoch) << SEQ_BITS | self.seq)
    }
}

impl fmt::Display for NodeKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "r{}e{}#{}", self.robot, self.epoch, self.seq)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_plain_and_symbol_ids() {
        assert_eq!(NodeKey::from_g2o_id(42).unwrap(), NodeKey::new(0, 0, 42));
        // distributed-mapper's README: 6989586621679009792 = 'a',0 and 7061644215716937728 = 'b',0.
        assert_eq!(NodeKey::from_g2o_id(6989586621679009792).unwrap(), NodeKey::new(0, 0, 0));
        assert_eq!(NodeKey::from_g2o_id(7061644215716937730).unwrap(), NodeKey::new(1, 0, 2));
        let labeled = (u64::from(b'c') << 56) | (3 << 48) | 77;
        assert_eq!(NodeKey::from_g2o_id(labeled).unwrap(), NodeKey::new(2, 3, 77));
        assert_eq!(NodeKey::from_g2o_id(u64::from(b'B') << 56 | 5).unwrap(), NodeKey::new(27, 0, 5));
        assert!(matches!(NodeKey::from_g2o_id(0x01 << 56), Err(KeyError::UnknownEncoding(_, 1))));
    }

    #[test]
    fn symbol_ids_round_trip() {
        for key in [NodeKey::new(0, 0, 0), NodeKey::new(5, 0, 219), NodeKey::new(51, 255, SEQ_MASK)] {
            assert_eq!(NodeKey::from_g2o_id(key.to_g2o_id().unwrap()).unwrap(), key);
        }
        assert_eq!(NodeKey::new(1, 0, 0).to_g2o_id().unwrap(), 7061644215716937728);
        assert!(NodeKey::new(52, 0, 0).to_g2o_id().is_err());
        assert!(NodeKey::new(0, 256, 0).to_g2o_id().is_err());
        assert!(NodeKey::new(0, 0, 1 << 48).to_g2o_id().is_err());
    }
}
