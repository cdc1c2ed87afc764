//! Field tables of the wire types, the layout fingerprint, and the macro that defines both.

/// One field of a `#[repr(C)]` wire type, as the compiler laid it out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    /// The field's name, as in the struct and in its ros2msg schema.
    pub name: &'static str,
    /// Byte offset inside the struct.
    pub offset: usize,
    /// Size in bytes.
    pub size: usize,
}

/// A type whose layout is known field by field and described by a ros2msg schema; its bytes
/// are viewed safely (zerocopy's derives check at compile time that it has no padding and
/// that every bit pattern is valid).
pub trait Layout: zerocopy::IntoBytes + zerocopy::FromBytes + zerocopy::Immutable {
    /// The fields in declaration order.
    const FIELDS: &'static [Field];
    /// The stable iceoryx2 type name (the same as `#[type_name]`).
    const TYPE_NAME: &'static str;
    /// The ros2msg schema name, e.g. `reckon_msgs/msg/Pose`.
    const SCHEMA_NAME: &'static str;
    /// The ros2msg definition text of this type alone, a `type name` line per field, made
    /// from the struct's fields (dependencies are added by [`crate::schema::ros2msg_text`]).
    fn schema_msg() -> String;
}

/// The ros2msg type of a field: a primitive, a fixed array of one, or a nested message.
pub trait Ros2Type {
    /// E.g. `uint16`, `float64[9]`, `reckon_msgs/SampleHeader`.
    fn ros2_type() -> String;
}

macro_rules! ros2_primitives {
    ($($rust:ty => $ros:literal),* $(,)?) => {
        $(impl Ros2Type for $rust {
            fn ros2_type() -> String {
                $ros.to_string()
            }
        })*
    };
}

ros2_primitives!(
    u8 => "uint8", i8 => "int8", u16 => "uint16", i16 => "int16", u32 => "uint32",
    i32 => "int32", u64 => "uint64", i64 => "int64", f32 => "float32", f64 => "float64",
);

impl<T: Ros2Type, const N: usize> Ros2Type for [T; N] {
    fn ros2_type() -> String {
        format!("{}[{N}]", T::ros2_type())
    }
}

impl<const N: usize> Ros2Type for crate::text::FixedText<N> {
    fn ros2_type() -> String {
        format!("uint8[{N}]")
    }
}

/// `pkg/Type` of a schema name `pkg/msg/Type`, as a nested field's type is written.
pub fn short_schema_name(schema_name: &str) -> String {
    schema_name.replacen("/msg/", "/", 1)
}

/// Defines a `#[repr(C)]`, `Copy`, `ZeroCopySend` wire struct and its [`Layout`].
macro_rules! wire_struct {
    (
        $(#[doc = $doc:literal])*
        #[type_name($type_name:literal)]
        #[schema($schema_name:literal)]
        pub struct $name:ident {
            $( $(#[doc = $field_doc:literal])* pub $field:ident : $ty:ty ),* $(,)?
        }
    ) => {
        $(#[doc = $doc])*
        #[repr(C)]
        #[derive(
            Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize,
            serde::Deserialize, zerocopy::IntoBytes, zerocopy::FromBytes, zerocopy::Immutable,
        )]
        #[serde(default)]
        #[type_name($type_name)]
        pub struct $name {
            $( $(#[doc = $field_doc])* pub $field: $ty ),*
        }

        impl $crate::layout::Layout for $name {
            const FIELDS: &'static [$crate::layout::Field] = &[
                $( $crate::layout::Field {
                    name: stringify!($field),
                    offset: core::mem::offset_of!($name, $field),
                    size: core::mem::size_of::<$ty>(),
                } ),*
            ];
            const TYPE_NAME: &'static str = $type_name;
            const SCHEMA_NAME: &'static str = $schema_name;
            fn schema_msg() -> String {
                let mut text = String::new();
                $(
                    text.push_str(&<$ty as $crate::layout::Ros2Type>::ros2_type());
                    text.push(' ');
                    text.push_str(stringify!($field));
                    text.push('\n');
                )*
                text
            }
        }

        impl $crate::layout::Ros2Type for $name {
            fn ros2_type() -> String {
                $crate::layout::short_schema_name($schema_name)
            }
        }
    };
}
pub(crate) use wire_struct;

/// FNV-1a, 64 bit: a stable hash that needs no dependency.
#[derive(Debug, Clone, Copy)]
pub struct Fnv1a(u64);

impl Default for Fnv1a {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv1a {
    /// Mixes `bytes` into the hash.
    pub fn write(&mut self, bytes: &[u8]) {
        for byte in bytes {
            self.0 ^= u64::from(*byte);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }

    /// Mixes a number into the hash.
    pub fn write_usize(&mut self, value: usize) {
        self.write(&(value as u64).to_le_bytes());
    }

    /// The hash so far.
    pub fn finish(&self) -> u64 {
        self.0
    }
}

/// Mixes one type's name, size, alignment and every field's name, offset and size.
pub fn fingerprint_type<T: Layout>(hash: &mut Fnv1a) {
    hash.write(T::TYPE_NAME.as_bytes());
    hash.write_usize(core::mem::size_of::<T>());
    hash.write_usize(core::mem::align_of::<T>());
    for field in T::FIELDS {
        hash.write(field.name.as_bytes());
        hash.write_usize(field.offset);
        hash.write_usize(field.size);
    }
}

/// The bytes of a wire struct: exactly its little-endian CDR body (it has no padding:
/// zerocopy's `IntoBytes` derive refuses to compile a type with any).
pub fn as_bytes<T: Layout>(value: &T) -> &[u8] {
    zerocopy::IntoBytes::as_bytes(value)
}

/// A wire struct from its bytes (the inverse of [`as_bytes`]); `None` on a size mismatch.
/// Every bit pattern is a valid value (zerocopy's `FromBytes` derive checks it), and the bytes
/// may be at any alignment.
pub fn from_bytes<T: Layout>(bytes: &[u8]) -> Option<T> {
    zerocopy::FromBytes::read_from_bytes(bytes).ok()
}
