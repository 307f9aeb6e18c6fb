"""Webhook signatures against the Standard Webhooks specification's own example."""
import base64
import hashlib
import hmac

from service.webhooks import sign, verify


def test_matches_the_specification_example():
    # The example in the Standard Webhooks specification (secret, id, timestamp, payload -> signature).
    sig = sign("whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw", "msg_p5jXN8AQM9LWM0D4loKWxJek", 1614265330,
               b'{"test": 2432232314}')
    assert sig == "v1,g0hM9SsE+OTPJTGt/tmIKtSyZlE3uFJELVlNIOLJ1OE="


def test_plain_secret_is_used_as_bytes_and_verify_takes_any_listed_signature():
    body = b'{"type":"bake.succeeded"}'
    expected = "v1," + base64.b64encode(hmac.new(b"s3cret", b"msg_1.1700000000." + body,
                                                 hashlib.sha256).digest()).decode()
    assert sign("s3cret", "msg_1", 1700000000, body) == expected
    assert verify("s3cret", "msg_1", 1700000000, body, "v1,bogus " + expected)
    assert not verify("s3cret", "msg_1", 1700000001, body, expected)
