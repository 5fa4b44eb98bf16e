//! JSON Schema for serde's internally tagged enums (the service's OpenAPI document, docs/design.md
//! §5.1 "Conformance"). A derived schema describes a newtype variant as `allOf` of the wrapped
//! struct and the tag, which no value satisfies when the struct denies unknown fields (the tag
//! itself is one); these helpers merge the tag into the variant's own object instead.
use utoipa::openapi::schema::{ObjectBuilder, OneOfBuilder, Schema, Type};
use utoipa::openapi::RefOr;

/// The object schema `body` with a required string property `tag` fixed to `value`.
pub fn tagged(tag: &str, value: &str, description: &str, body: RefOr<Schema>) -> RefOr<Schema> {
    let mut body = body;
    if let RefOr::T(Schema::Object(object)) = &mut body {
        object.properties.insert(tag.into(), tag_property(value));
        object.required.insert(0, tag.into());
        object.description = Some(description.into());
    }
    body
}

/// An object with only the tag, for a unit variant.
pub fn tag_only(tag: &str, value: &str, description: &str) -> RefOr<Schema> {
    tagged(
        tag,
        value,
        description,
        ObjectBuilder::new().schema_type(Type::Object).into(),
    )
}

/// Exactly one of the variants.
pub fn one_of(
    description: &str,
    variants: impl IntoIterator<Item = RefOr<Schema>>,
) -> RefOr<Schema> {
    let mut one = OneOfBuilder::new().description(Some(description));
    for v in variants {
        one = one.item(v);
    }
    one.into()
}

fn tag_property(value: &str) -> RefOr<Schema> {
    ObjectBuilder::new()
        .schema_type(Type::String)
        .enum_values(Some([value]))
        .into()
}
