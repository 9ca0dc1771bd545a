//! The recording's channels: one per topic of the contract, each message
//! the sample's exact contract bytes, so a replay sees what the stack saw,
//! bit for bit.

use sepf_msgs::{
    CloudHeader, Heartbeat, OperatorCommand, Point, VehicleState, VelocityReference, TOPICS,
};

/// Message encoding of the contract channels: the payload's C layout as in
/// `crates/msgs/CONTRACT.md` (little endian, no padding).
pub const CONTRACT_MESSAGE_ENCODING: &str = "sepf-contract";

/// Schema encoding of the contract channels: the schema's data is a short
/// text naming the layout (the layout itself is the contract's table).
pub const CONTRACT_SCHEMA_ENCODING: &str = "sepf-contract";

/// The schema name of `sensor/points` messages: the user header's type
/// name, then the element's, as one message holds both.
pub const CLOUD_SCHEMA_NAME: &str = "sepf.CloudHeader.v1+sepf.Point.v1[]";

/// One contract channel.
#[derive(Debug, Clone, Copy)]
pub struct ContractChannel {
    /// The topic (the iceoryx2 service name) as the MCAP topic.
    pub topic: &'static str,
    /// The contract type name and version.
    pub schema_name: &'static str,
    /// The schema record's data.
    pub schema_text: &'static str,
    /// Bytes of one message (for clouds: of the header; points follow).
    pub size: usize,
}

/// The contract channels, in topic-id order (`sepf_msgs::TopicId`), so
/// index = topic id.
pub const CONTRACT_CHANNELS: [ContractChannel; 5] = [
    ContractChannel {
        topic: TOPICS[0].service,
        schema_name: CLOUD_SCHEMA_NAME,
        schema_text: "sepf.CloudHeader.v1 (40 bytes) followed by num_points x sepf.Point.v1 \
                      (12 bytes: f32 x, y, z, body FLU, m); C layout, little endian; \
                      crates/msgs/CONTRACT.md",
        size: core::mem::size_of::<CloudHeader>(),
    },
    ContractChannel {
        topic: TOPICS[1].service,
        schema_name: TOPICS[1].payload_type_name,
        schema_text: "sepf.OperatorCommand.v1 (48 bytes); C layout, little endian; \
                      crates/msgs/CONTRACT.md",
        size: core::mem::size_of::<OperatorCommand>(),
    },
    ContractChannel {
        topic: TOPICS[2].service,
        schema_name: TOPICS[2].payload_type_name,
        schema_text: "sepf.VehicleState.v1 (96 bytes); C layout, little endian; \
                      crates/msgs/CONTRACT.md",
        size: core::mem::size_of::<VehicleState>(),
    },
    ContractChannel {
        topic: TOPICS[3].service,
        schema_name: TOPICS[3].payload_type_name,
        schema_text: "sepf.VelocityReference.v1 (184 bytes); C layout, little endian; \
                      crates/msgs/CONTRACT.md",
        size: core::mem::size_of::<VelocityReference>(),
    },
    ContractChannel {
        topic: TOPICS[4].service,
        schema_name: TOPICS[4].payload_type_name,
        schema_text: "sepf.Heartbeat.v1 (208 bytes); C layout, little endian; \
                      crates/msgs/CONTRACT.md",
        size: core::mem::size_of::<Heartbeat>(),
    },
];

/// The bytes of a contract payload, as laid out in shared memory.
pub fn payload_bytes<T: sepf_node::Message>(msg: &T) -> &[u8] {
    // SAFETY: every contract payload is `#[repr(C)]`, `Copy`, without
    // padding (every gap is an explicit `_reserved` field; crates/msgs'
    // tests pin sizes and offsets), so all of its bytes are initialised.
    unsafe {
        core::slice::from_raw_parts((msg as *const T).cast::<u8>(), core::mem::size_of::<T>())
    }
}

/// The bytes of a cloud header.
pub fn header_bytes(header: &CloudHeader) -> &[u8] {
    // SAFETY: as in `payload_bytes`: `#[repr(C)]`, no padding (40 bytes of
    // u64, u64, u64, u32 x 4).
    unsafe {
        core::slice::from_raw_parts(
            (header as *const CloudHeader).cast::<u8>(),
            core::mem::size_of::<CloudHeader>(),
        )
    }
}

/// The bytes of a point slice.
pub fn point_bytes(points: &[Point]) -> &[u8] {
    // SAFETY: `Point` is `#[repr(C)]` of three f32 (12 bytes, align 4, no
    // padding), so a slice of them is `len * 12` initialised bytes.
    unsafe {
        core::slice::from_raw_parts(points.as_ptr().cast::<u8>(), core::mem::size_of_val(points))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channels_follow_the_topic_ids_and_the_contract_names() {
        for (i, c) in CONTRACT_CHANNELS.iter().enumerate() {
            assert_eq!(sepf_msgs::TopicId::ALL[i].topic().service, c.topic);
            assert!(c.size <= crate::writer::FIXED_MAX);
            assert!(c
                .schema_text
                .starts_with(c.schema_name.split('+').next().unwrap()));
        }
        assert_eq!(
            CONTRACT_CHANNELS[3].schema_name,
            "sepf.VelocityReference.v1"
        );
    }

    #[test]
    fn bytes_are_the_memory_layout() {
        let cmd = OperatorCommand {
            seq: 7,
            v_in: [1.0, 2.0, 3.0],
            flags: 1,
            ..Default::default()
        };
        let b = payload_bytes(&cmd);
        assert_eq!(b.len(), 48);
        assert_eq!(&b[0..8], &7u64.to_le_bytes());
        assert_eq!(&b[24..28], &1.0f32.to_le_bytes());
        assert_eq!(&b[40..44], &1u32.to_le_bytes());
        let pts = [Point::new(1.0, -2.0, 0.5)];
        assert_eq!(&point_bytes(&pts)[4..8], &(-2.0f32).to_le_bytes());
    }
}
