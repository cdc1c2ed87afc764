//! The macro behind every enumeration that travels as a `u8`: the named constants (what the
//! wire structs hold), every value, each value's name and back, and a Rust enum with
//! `TryFrom<u8>` for code that wants the type. An unknown byte is never undefined behaviour:
//! its name is "unknown" and `TryFrom` refuses it.

/// Defines `pub mod $module` with a `pub const` per value, `ALL`, `name`, `from_name` and the
/// enum `$Enum` (`TryFrom<u8>`, `Into<u8>`, `name`).
macro_rules! wire_enum {
    (
        $(#[doc = $doc:literal])*
        pub mod $module:ident as $Enum:ident {
            $(
                $(#[doc = $value_doc:literal])*
                $CONST:ident ($Variant:ident) = $value:literal, $name:literal;
            )+
        }
    ) => {
        $(#[doc = $doc])*
        pub mod $module {
            $(
                $(#[doc = $value_doc])*
                pub const $CONST: u8 = $value;
            )+

            /// Every value, in order.
            pub const ALL: &[u8] = &[$($CONST),+];

            /// The name of a byte; "unknown" for a byte that is none of these.
            pub fn name(value: u8) -> &'static str {
                match value {
                    $($CONST => $name,)+
                    _ => "unknown",
                }
            }

            /// The byte of a name (as [`name`] gives it).
            pub fn from_name(name: &str) -> Option<u8> {
                match name {
                    $($name => Some($CONST),)+
                    _ => None,
                }
            }

            /// The values as a Rust enum (the wire holds the `u8`).
            #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
            #[repr(u8)]
            pub enum $Enum {
                $(
                    $(#[doc = $value_doc])*
                    $Variant = $value,
                )+
            }

            impl $Enum {
                /// Its name.
                pub fn name(self) -> &'static str {
                    name(self as u8)
                }
            }

            impl TryFrom<u8> for $Enum {
                /// The byte that is none of the values.
                type Error = u8;

                fn try_from(value: u8) -> Result<Self, u8> {
                    match value {
                        $($CONST => Ok($Enum::$Variant),)+
                        other => Err(other),
                    }
                }
            }

            impl From<$Enum> for u8 {
                fn from(value: $Enum) -> u8 {
                    value as u8
                }
            }

            impl core::fmt::Display for $Enum {
                fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                    f.write_str(self.name())
                }
            }
        }
    };
}
pub(crate) use wire_enum;
