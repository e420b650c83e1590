//! Transport-neutral classic CAN frame.

/// A classic CAN frame with an 11-bit ID (what the SocketCAN layer converts
/// to/from `can_frame`). Bytes past `dlc` are ignored and should be zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct CanFrame {
    /// 11-bit standard identifier.
    pub id: u16,
    /// Data length code (0..=8).
    pub dlc: u8,
    /// Payload (bytes past `dlc` ignored).
    pub data: [u8; 8],
}

impl CanFrame {
    /// Frame from an ID and up to 8 payload bytes (zero-padded); `None` if
    /// `payload` is longer than 8 bytes or `id` exceeds 11 bits.
    pub fn from_slice(id: u16, payload: &[u8]) -> Option<Self> {
        if payload.len() > 8 || id > crate::ids::MAX_STANDARD_ID {
            return None;
        }
        let mut data = [0u8; 8];
        data[..payload.len()].copy_from_slice(payload);
        Some(CanFrame {
            id,
            dlc: payload.len() as u8,
            data,
        })
    }

    /// The valid payload bytes (`data[..dlc]`, at most 8).
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.dlc.min(8))]
    }
}
