//! Contract payloads read back from their bytes (`crates/msgs/CONTRACT.md`:
//! C layout, little endian, no padding), as the recorder keeps them and a
//! recording holds them.

use sepf_msgs::{CloudHeader, Heartbeat, OperatorCommand, VehicleState, VelocityReference};

mod sealed {
    pub trait Sealed {}
}

/// A fixed-size contract payload: `#[repr(C)]` plain numbers without
/// padding, for which every bit pattern is a value. Sealed: only the
/// contract's types qualify, which is what makes [`from_bytes`] sound.
pub trait ContractPayload: sealed::Sealed + Copy + Default {}

macro_rules! contract_payload {
    ($($t:ty),*) => {$(
        impl sealed::Sealed for $t {}
        impl ContractPayload for $t {}
    )*};
}
contract_payload!(
    CloudHeader,
    OperatorCommand,
    VehicleState,
    VelocityReference,
    Heartbeat
);

/// The payload whose exact bytes are `data`; `None` when the length is not
/// the payload's size.
pub fn from_bytes<T: ContractPayload>(data: &[u8]) -> Option<T> {
    if data.len() != core::mem::size_of::<T>() {
        return None;
    }
    let mut value = T::default();
    // SAFETY: `T` is one of the sealed contract payloads: `#[repr(C)]`,
    // plain numbers without padding (crates/msgs' tests pin sizes and
    // offsets), so every bit pattern is a value; the length is checked
    // above, and the copy goes into an owned, aligned `T`.
    unsafe {
        core::ptr::copy_nonoverlapping(
            data.as_ptr(),
            (&mut value as *mut T).cast::<u8>(),
            data.len(),
        );
    }
    Some(value)
}

/// A `sensor/points` message (header, then `num_points` x 12 bytes) split
/// into its header and its point bytes; `None` when it is shorter than a
/// header or the rest is not whole points.
pub fn split_cloud(data: &[u8]) -> Option<(CloudHeader, &[u8])> {
    let header_len = core::mem::size_of::<CloudHeader>();
    let header: CloudHeader = from_bytes(data.get(..header_len)?)?;
    let points = &data[header_len..];
    points
        .len()
        .is_multiple_of(POINT_BYTES)
        .then_some((header, points))
}

/// Bytes of one `sepf.Point.v1`: f32 x, y, z.
pub const POINT_BYTES: usize = 12;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_payload_comes_back_from_its_bytes_and_a_wrong_length_is_refused() {
        let cmd = OperatorCommand {
            seq: 7,
            v_in: [1.0, -2.0, 0.5],
            flags: 1,
            ..Default::default()
        };
        let mut bytes = vec![0u8; core::mem::size_of::<OperatorCommand>()];
        bytes[0..8].copy_from_slice(&7u64.to_le_bytes());
        bytes[24..28].copy_from_slice(&1.0f32.to_le_bytes());
        bytes[28..32].copy_from_slice(&(-2.0f32).to_le_bytes());
        bytes[32..36].copy_from_slice(&0.5f32.to_le_bytes());
        bytes[40..44].copy_from_slice(&1u32.to_le_bytes());
        assert_eq!(from_bytes::<OperatorCommand>(&bytes), Some(cmd));
        assert_eq!(from_bytes::<OperatorCommand>(&bytes[1..]), None);
    }

    #[test]
    fn a_cloud_splits_into_header_and_whole_points() {
        let mut data = vec![0u8; 40 + 24];
        data[24..28].copy_from_slice(&2u32.to_le_bytes());
        let (header, points) = split_cloud(&data).unwrap();
        assert_eq!(header.num_points, 2);
        assert_eq!(points.len(), 24);
        assert!(split_cloud(&data[..50]).is_none());
        assert!(split_cloud(&data[..39]).is_none());
    }
}
